//! `ListCheckpoints` without rereading the run: what each checkpoint file
//! says (size, SHA-256, policy version, write time) is kept per file and
//! reused while the file is unchanged, so a call costs one directory
//! listing and one `stat` per file instead of reading and hashing every
//! checkpoint. Many clients polling a long run's list then cost the
//! training loop next to nothing.
//!
//! One listing runs at a time ([`Listing::list_async`]): callers that come
//! together (a herd of dashboards polling in step) wait their turn without
//! holding a thread, instead of each taking a blocking thread and all of
//! them crowding the training loop off the CPU at once. A cached listing
//! takes microseconds, so the queue drains fast.
//!
//! A file counts as unchanged while its size, modification time and inode
//! are: checkpoints are written to a temporary file and renamed into place
//! ([`crate::store`]), so a rewritten step always has a new inode.

use std::collections::HashMap;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use eeac_proto::v1;

use crate::error::{LearnerError, Result};
use crate::store;

/// What identifies one version of a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Stamp {
    len: u64,
    modified: Option<SystemTime>,
    inode: u64,
}

impl Stamp {
    fn of(path: &Path) -> Result<Stamp> {
        let m = std::fs::metadata(path).map_err(LearnerError::io("cannot read", path))?;
        Ok(Stamp { len: m.len(), modified: m.modified().ok(), inode: m.ino() })
    }
}

/// The checkpoint files described so far, by path.
#[derive(Debug)]
pub(super) struct Listing {
    known: Mutex<HashMap<PathBuf, (Stamp, v1::CheckpointInfo)>>,
    /// One listing at a time.
    turn: Arc<tokio::sync::Semaphore>,
}

impl Default for Listing {
    fn default() -> Listing {
        Listing { known: Mutex::default(), turn: Arc::new(tokio::sync::Semaphore::new(1)) }
    }
}

impl Listing {
    /// [`Listing::list`] on a blocking thread, one call at a time.
    pub(super) async fn list_async(self: &Arc<Self>, dir: PathBuf) -> Result<Vec<v1::CheckpointInfo>> {
        let failed = |dir: &Path, e| LearnerError::io("cannot list", dir)(std::io::Error::other(e));
        // The semaphore is never closed.
        let turn = self.turn.clone().acquire_owned().await.map_err(|e| failed(&dir, e.to_string()))?;
        let (listing, at) = (self.clone(), dir.clone());
        tokio::task::spawn_blocking(move || {
            let _turn = turn;
            listing.list(&dir)
        })
        .await
        .map_err(|e| failed(&at, e.to_string()))?
    }

    /// Every checkpoint file in `dir`, oldest first, as `ListCheckpoints`
    /// reports it. A corrupt file is listed with policy version 0 (the list
    /// shows what is on disk).
    pub(super) fn list(&self, dir: &Path) -> Result<Vec<v1::CheckpointInfo>> {
        let files = store::list(dir)?;
        let mut out = Vec::with_capacity(files.len());
        let mut fresh = HashMap::with_capacity(files.len());
        // A copy, so that concurrent calls all use it and none holds the
        // lock while reading files.
        let known = self.known.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
        for (step, path) in files {
            let stamp = Stamp::of(&path)?;
            let info = match known.get(&path) {
                Some((was, info)) if *was == stamp => info.clone(),
                _ => describe(step, &path)?,
            };
            out.push(info.clone());
            fresh.insert(path, (stamp, info));
        }
        // Files gone from the directory are forgotten with the old map.
        *self.known.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = fresh;
        Ok(out)
    }
}

/// Reads the file at `path` and describes it.
fn describe(step: u64, path: &Path) -> Result<v1::CheckpointInfo> {
    let bytes = std::fs::read(path).map_err(LearnerError::io("cannot read", path))?;
    let version = eeac_common::checkpoint::Checkpoint::from_bytes(&bytes).map_or(0, |c| c.meta.policy_version);
    Ok(v1::CheckpointInfo { policy_version: version, ..super::checkpoints::file_info(step, path, &bytes) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scratch::Scratch;

    #[test]
    fn a_cached_listing_matches_a_fresh_read_and_follows_rewrites_and_removals() {
        let dir = Scratch::new("listing");
        std::fs::create_dir_all(&dir).expect("dir");
        let write = |step: u64, bytes: &[u8]| {
            // As the store writes: a temporary file renamed into place.
            let tmp = dir.join("tmp");
            std::fs::write(&tmp, bytes).expect("write");
            std::fs::rename(&tmp, dir.join(eeac_common::checkpoint::file_name(step))).expect("rename");
        };
        write(100, b"first");
        write(200, b"second");
        let listing = Listing::default();
        let fresh = |l: &Listing| l.list(&dir).expect("list");
        let a = fresh(&listing);
        assert_eq!(a.iter().map(|c| c.step).collect::<Vec<_>>(), [100, 200]);
        assert_eq!(a[0].sha256, super::super::sha256_hex(b"first"));
        assert_eq!(a, fresh(&Listing::default()), "cached and uncached agree");
        assert_eq!(a, fresh(&listing), "a second call gives the same");
        // A rewritten step is read again (same size, other bytes).
        write(100, b"FIRST");
        let b = fresh(&listing);
        assert_eq!(b[0].sha256, super::super::sha256_hex(b"FIRST"));
        assert_eq!(b, fresh(&Listing::default()));
        // A removed file leaves the list and the cache.
        std::fs::remove_file(dir.join(eeac_common::checkpoint::file_name(200))).expect("remove");
        assert_eq!(fresh(&listing).len(), 1);
        assert_eq!(listing.known.lock().expect("lock").len(), 1);
    }
}
