//! Checkpoints on disk: atomic writes, listing, verified loads.
//!
//! A checkpoint is written to a hidden temporary file in the same
//! directory, flushed to disk (`fsync`), renamed over its final name and the
//! directory entry flushed, so a crash leaves either the old set of files or
//! the new one, never a torn file under a checkpoint's name. Loads verify the
//! digest (see `eeac_common::checkpoint`); [`latest_valid`] skips corrupt
//! files with a warning instead of failing the run.
//!
//! A file a run appends to ([`AppendFile`]: `progress.csv`, TensorBoard
//! event files) holds what it could not write yet in memory, and cuts a
//! partly written append back off, so a failed append (a full disk) neither
//! tears a row nor loses one, and a retry never doubles one.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use eeac_common::checkpoint::{self, Checkpoint};

use crate::error::{LearnerError, Result};

/// Writes `bytes` to `path` atomically: to a hidden temporary file beside
/// it, flushed, renamed over `path`, and the directory entry flushed. On
/// failure the temporary file is removed and `path` is untouched. The
/// temporary file is named after this process, so processes writing the
/// same path at once (parallel sweep jobs) never share one.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path.file_name().map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let written = (|| {
        let mut f = fs::File::create(&tmp).map_err(LearnerError::io("cannot create", &tmp))?;
        f.write_all(bytes).map_err(LearnerError::io("cannot write", &tmp))?;
        f.sync_all().map_err(LearnerError::io("cannot flush", &tmp))?;
        fs::rename(&tmp, path).map_err(LearnerError::io("cannot rename into", path))
    })();
    if written.is_err() {
        // Leave no half-written temporary behind.
        let _ = fs::remove_file(&tmp);
    }
    written?;
    // Persist the rename itself.
    fs::File::open(&dir).and_then(|d| d.sync_all()).map_err(LearnerError::io("cannot flush", &dir))
}

/// Writes `checkpoint` into `dir` under its step's name, atomically, and
/// returns the path.
pub fn write_atomic(dir: &Path, checkpoint: &Checkpoint) -> Result<PathBuf> {
    fs::create_dir_all(dir).map_err(LearnerError::io("cannot create", dir))?;
    let path = dir.join(checkpoint::file_name(checkpoint.meta.step));
    write_bytes_atomic(&path, &checkpoint.to_bytes()?)?;
    Ok(path)
}

/// Appends `bytes`, whole lines each ending in a line break, to `file`
/// (opened in append mode), and with `to_disk` flushes them to the disk
/// (`fdatasync`) before returning. It is the one way eeac appends to its
/// CSV files, and its policy is theirs:
///
/// * **One `write` per append.** A row is handed to the OS whole, in the
///   call that appends it, never in pieces: a process killed between two
///   appends (`kill -9`) leaves every row it appended, each whole.
/// * **To the disk where a row is dear.** The sweep's `results.csv` is
///   flushed after every run's rows (`to_disk`), which cost a training run
///   each. `progress.csv` gets a row per update, too often to flush each:
///   its rows reach the disk at every checkpoint, so after a crash of the
///   machine it holds at least the rows up to the checkpoint a resumed run
///   starts from.
/// * **A torn last line is cut off.** A write cut short (the machine
///   losing power, or a kill that lands while the kernel copies a row
///   across a page boundary) can leave part of a row with no line break.
///   Before appending to a file again, the writer calls [`cut_torn_line`],
///   so the next row starts on its own line and no reader sees half a row.
/// * **Under the file's lock.** The append and the cut each hold an
///   exclusive lock on the file (`flock`), so a writer opening a file that
///   another process appends to (parallel sweep jobs on one `results.csv`)
///   never takes a row still being written for a torn one. A killed
///   process's lock goes with it.
///
/// The live evaluator's `checkpoints.csv` is not appended: it is rewritten
/// whole with [`write_bytes_atomic`], which never shows a partial file.
pub fn append_lines(file: &mut fs::File, bytes: &[u8], to_disk: bool) -> std::io::Result<()> {
    file.lock()?;
    let appended = (|| {
        if !bytes.is_empty() {
            file.write_all(bytes)?;
        }
        if to_disk {
            file.sync_data()?;
        }
        Ok(())
    })();
    let unlocked = file.unlock();
    appended.and(unlocked)
}

/// Cuts a line file at `path` back to its last line break, removing the
/// torn row an interrupted append left (see [`append_lines`]); a missing
/// file, an empty one or one that ends in a line break is left alone.
/// Returns how many bytes were cut off.
pub fn cut_torn_line(path: &Path) -> Result<u64> {
    let mut file = match fs::OpenOptions::new().read(true).write(true).open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(LearnerError::io("cannot open", path)(e)),
    };
    file.lock().map_err(LearnerError::io("cannot lock", path))?;
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut file, &mut bytes).map_err(LearnerError::io("cannot read", path))?;
    if bytes.last().is_none_or(|&b| b == b'\n') {
        return Ok(0);
    }
    let keep = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    file.set_len(keep as u64).map_err(LearnerError::io("cannot cut back", path))?;
    file.sync_data().map_err(LearnerError::io("cannot flush", path))?;
    let cut = (bytes.len() - keep) as u64;
    tracing::warn!("{}: cut off a torn last line ({cut} bytes) left by an interrupted append", path.display());
    // The lock goes with the file.
    Ok(cut)
}

/// A file written by appending, that survives failed appends: bytes are
/// queued ([`AppendFile::queue`]) and written by [`AppendFile::flush`]; a
/// flush that fails cuts the file back to the end of the last flush that
/// succeeded and keeps every queued byte for the next one. So the file only
/// ever holds whole flushes, each once, in order.
#[derive(Debug)]
pub struct AppendFile {
    /// The open file (append mode, so writes land at its end).
    file: fs::File,
    /// Its path, for errors.
    path: PathBuf,
    /// Its length after the last flush that succeeded, bytes.
    committed: u64,
    /// Queued bytes not yet written.
    pending: Vec<u8>,
    /// A failed append left bytes past `committed` that could not be cut
    /// off yet.
    torn: bool,
}

impl AppendFile {
    /// Opens `path` for appending, creating it if needed (`create_new`:
    /// refuse an existing file).
    pub fn open(path: &Path, create_new: bool) -> Result<AppendFile> {
        let mut options = fs::OpenOptions::new();
        if create_new {
            options.create_new(true);
        } else {
            options.create(true);
        }
        let file = options.append(true).open(path).map_err(LearnerError::io("cannot open", path))?;
        let committed = file.metadata().map_err(LearnerError::io("cannot read", path))?.len();
        Ok(AppendFile { file, path: path.to_path_buf(), committed, pending: Vec::new(), torn: false })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Adds `bytes` to what the next flush writes.
    pub fn queue(&mut self, bytes: &[u8]) {
        self.pending.extend_from_slice(bytes);
    }

    /// Queued bytes not yet written.
    pub fn pending_bytes(&self) -> usize {
        self.pending.len()
    }

    /// Writes everything queued, to the OS (no `fsync`). On failure the
    /// file is cut back to where it was and the bytes stay queued.
    pub fn flush(&mut self) -> Result<()> {
        if self.torn {
            // An earlier failed append could not be cut off: do it first.
            self.file.set_len(self.committed).map_err(LearnerError::io("cannot cut back", &self.path))?;
            self.torn = false;
        }
        if self.pending.is_empty() {
            return Ok(());
        }
        if let Err(e) = append_lines(&mut self.file, &self.pending, false) {
            // A short write may have left part of the queue: remove it, so
            // the retry neither doubles nor tears it (shrinking needs no
            // space).
            self.torn = self.file.set_len(self.committed).is_err();
            return Err(LearnerError::io("cannot write", &self.path)(e));
        }
        self.committed += self.pending.len() as u64;
        self.pending.clear();
        Ok(())
    }

    /// Flushes what has been written to the disk (`fdatasync`).
    pub fn sync(&mut self) -> Result<()> {
        append_lines(&mut self.file, &[], true).map_err(LearnerError::io("cannot flush", &self.path))
    }
}

/// Checkpoint files in `dir` as `(step, path)`, oldest first. A missing
/// directory has none.
pub fn list(dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(LearnerError::io("cannot list", dir)(e)),
    };
    let mut out = Vec::new();
    for entry in entries {
        let entry = entry.map_err(LearnerError::io("cannot list", dir))?;
        let name = entry.file_name();
        if let Some(step) = name.to_str().and_then(checkpoint::step_of_file_name) {
            out.push((step, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// Reads and verifies one checkpoint file.
pub fn load(path: &Path) -> Result<Checkpoint> {
    let bytes = fs::read(path).map_err(LearnerError::io("cannot read", path))?;
    Checkpoint::from_bytes(&bytes).map_err(|e| {
        // Name the file once and keep the reason without a second
        // "invalid checkpoint:" prefix.
        let reason = match e {
            eeac_common::Error::InvalidCheckpoint(reason) => reason,
            other => other.to_string(),
        };
        LearnerError::Common(eeac_common::Error::InvalidCheckpoint(format!("{}: {reason}", path.display())))
    })
}

/// The newest checkpoint in `dir` that verifies; corrupt ones are reported
/// and skipped.
pub fn latest_valid(dir: &Path) -> Result<Option<(PathBuf, Checkpoint)>> {
    for (_, path) in list(dir)?.into_iter().rev() {
        match load(&path) {
            Ok(c) => return Ok(Some((path, c))),
            Err(e) => tracing::warn!("skipping corrupt checkpoint: {e}"),
        }
    }
    Ok(None)
}

/// A tiny filesystem for tests of full and read-only disks: a `tmpfs`
/// mounted for the test's lifetime, where this process may mount one.
#[cfg(test)]
pub(crate) mod tiny_fs {
    use std::path::{Path, PathBuf};
    use std::process::Command;

    /// A mounted `tmpfs`; unmounted and removed on drop.
    pub struct TinyFs(PathBuf);

    fn mount(args: &[&str], at: &Path) -> Result<(), String> {
        let out = Command::new("mount").args(args).arg(at).output().map_err(|e| format!("no mount command: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!("cannot mount a tmpfs here: {}", String::from_utf8_lossy(&out.stderr).trim()))
        }
    }

    impl TinyFs {
        /// Mounts a `tmpfs` of `size` (`mount`'s syntax: `1m`) at a fresh
        /// directory named after `name`, or says why it cannot.
        pub fn mount(name: &str, size: &str) -> Result<TinyFs, String> {
            let dir = std::env::temp_dir().join(format!("eeac-tinyfs-{}-{name}", std::process::id()));
            std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
            let options = format!("size={size}");
            mount(&["-t", "tmpfs", "-o", &options, "tmpfs"], &dir).inspect_err(|_| {
                let _ = std::fs::remove_dir(&dir);
            })?;
            Ok(TinyFs(dir))
        }

        /// A 1 MiB one, or `None` after printing why there is none (the
        /// test is then skipped).
        pub fn or_skip(name: &str) -> Option<TinyFs> {
            TinyFs::mount(name, "1m").inspect_err(|why| eprintln!("skipped: {why}")).ok()
        }

        /// Its mount point.
        pub fn path(&self) -> &Path {
            &self.0
        }

        /// Makes it read-only.
        pub fn make_read_only(&self) {
            mount(&["-o", "remount,ro"], &self.0).expect("remount read-only");
        }

        /// Fills it up with a file `filler`, so the next write that needs a
        /// new page fails (`ENOSPC`).
        pub fn fill(&self) {
            use std::io::Write;
            let mut f = std::fs::File::create(self.0.join("filler")).expect("create filler");
            let page = [0u8; 4096];
            while f.write_all(&page).is_ok() {}
        }

        /// Gives the space back.
        pub fn unfill(&self) {
            std::fs::remove_file(self.0.join("filler")).expect("remove filler");
        }
    }

    impl Drop for TinyFs {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg("-l").arg(&self.0).status();
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::tiny_fs::TinyFs;
    use super::*;
    use crate::Learner;
    use crate::scratch::Scratch;
    use eeac_common::Config;

    /// Names in `dir` that are no checkpoint (temporary files left over).
    fn strays(dir: &Path) -> Vec<String> {
        fs::read_dir(dir)
            .expect("dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .filter(|n| checkpoint::step_of_file_name(n).is_none() && n != "filler")
            .collect()
    }

    fn scratch(name: &str) -> Scratch {
        Scratch::new(&format!("store-{name}"))
    }

    fn checkpoint_at(step: u64) -> Checkpoint {
        let mut c = Learner::new(&Config::default()).checkpoint("t");
        c.meta.step = step;
        c
    }

    #[test]
    fn writes_lists_and_loads_newest_valid() {
        let dir = scratch("newest");
        for step in [100_000, 300_000, 200_000] {
            write_atomic(&dir, &checkpoint_at(step)).expect("writes");
        }
        let steps: Vec<u64> = list(&dir).expect("lists").into_iter().map(|(s, _)| s).collect();
        assert_eq!(steps, [100_000, 200_000, 300_000]);
        // No temporary file is left behind.
        assert_eq!(fs::read_dir(&dir).expect("dir").count(), 3);
        // Corrupt the newest: the one before it is chosen.
        let newest = dir.join(checkpoint::file_name(300_000));
        let mut bytes = fs::read(&newest).expect("read");
        let last = bytes.len() - 3;
        bytes[last] ^= 0xFF;
        fs::write(&newest, bytes).expect("write");
        assert!(load(&newest).expect_err("corrupt refused").to_string().contains("checksum"));
        let (path, c) = latest_valid(&dir).expect("lists").expect("one is valid");
        assert_eq!(c.meta.step, 200_000);
        assert_eq!(path, dir.join(checkpoint::file_name(200_000)));
        // A truncated file is refused too.
        fs::write(&newest, b"12345678").expect("write");
        assert!(load(&newest).is_err());
    }

    #[test]
    fn missing_directory_has_no_checkpoints() {
        assert!(list(&scratch("missing")).expect("lists").is_empty());
        assert!(latest_valid(&scratch("missing")).expect("lists").is_none());
    }

    #[test]
    fn a_write_into_a_missing_directory_fails_cleanly() {
        let dir = scratch("missing-dir");
        let err = write_bytes_atomic(&dir.join("x.bin"), b"abc").expect_err("no directory");
        assert!(err.to_string().contains("cannot create") && err.to_string().contains(".x.bin."), "{err}");
        assert!(!dir.exists(), "nothing was created");
        // A checkpoint directory that cannot be made (a file in the way).
        fs::create_dir_all(&dir).expect("dir");
        fs::write(dir.join("file"), b"").expect("file");
        let err = write_atomic(&dir.join("file/checkpoints"), &checkpoint_at(1000)).expect_err("not a directory");
        assert!(err.to_string().contains("cannot create"), "{err}");
    }

    #[test]
    fn a_failed_write_into_a_read_only_directory_leaves_the_previous_checkpoint() {
        use std::os::unix::fs::PermissionsExt;
        let mode = |dir: &Path, m: u32| fs::set_permissions(dir, fs::Permissions::from_mode(m)).expect("chmod");
        // Without the right to write (an unprivileged process): a directory
        // without write permission.
        let dir = scratch("read-only");
        write_atomic(&dir, &checkpoint_at(1000)).expect("writes");
        mode(&dir, 0o555);
        let enforced = fs::File::create(dir.join("probe")).is_err();
        let _ = fs::remove_file(dir.join("probe"));
        if enforced {
            refused_leaving_step_1000(&dir, "Permission denied");
        }
        mode(&dir, 0o755);
        // With it (root): a file system mounted read-only.
        if enforced {
            return;
        }
        let Some(fs_) = TinyFs::or_skip("store-ro") else { return };
        let dir = fs_.path().join("checkpoints");
        write_atomic(&dir, &checkpoint_at(1000)).expect("writes");
        fs_.make_read_only();
        refused_leaving_step_1000(&dir, "Read-only file system");
    }

    /// A write into `dir`, which holds the checkpoint of step 1000 and
    /// cannot be written, fails with `why`, leaves nothing behind and keeps
    /// that checkpoint, also when it would rewrite it.
    fn refused_leaving_step_1000(dir: &Path, why: &str) {
        let before = fs::read(dir.join(checkpoint::file_name(1000))).expect("read");
        let err = write_atomic(dir, &checkpoint_at(2000)).expect_err("cannot write");
        assert!(err.to_string().contains(why), "{err}");
        let mut other = checkpoint_at(1000);
        other.meta.policy_version = 99;
        assert!(write_atomic(dir, &other).is_err());
        assert!(strays(dir).is_empty(), "{:?}", strays(dir));
        assert_eq!(fs::read(dir.join(checkpoint::file_name(1000))).expect("read"), before);
        let (_, c) = latest_valid(dir).expect("lists").expect("one");
        assert_eq!((c.meta.step, c.meta.policy_version), (1000, checkpoint_at(1000).meta.policy_version));
    }

    #[test]
    fn a_full_disk_fails_a_checkpoint_write_cleanly_and_space_coming_back_ends_it() {
        let Some(fs_) = TinyFs::or_skip("store-full") else { return };
        let dir = fs_.path().join("checkpoints");
        write_atomic(&dir, &checkpoint_at(1000)).expect("writes");
        fs_.fill();
        let err = write_atomic(&dir, &checkpoint_at(2000)).expect_err("full");
        assert!(err.to_string().contains("No space left on device"), "{err}");
        assert!(strays(&dir).is_empty(), "{:?}", strays(&dir));
        let steps: Vec<u64> = list(&dir).expect("lists").into_iter().map(|(s, _)| s).collect();
        assert_eq!(steps, [1000]);
        assert_eq!(latest_valid(&dir).expect("lists").expect("one").1.meta.step, 1000);
        fs_.unfill();
        write_atomic(&dir, &checkpoint_at(2000)).expect("space is back");
        assert_eq!(latest_valid(&dir).expect("lists").expect("one").1.meta.step, 2000);
    }

    #[test]
    fn an_append_file_on_a_full_disk_keeps_rows_whole_and_writes_each_once_later() {
        let Some(fs_) = TinyFs::or_skip("store-append") else { return };
        let path = fs_.path().join("log.csv");
        let mut f = AppendFile::open(&path, false).expect("opens");
        let row = |i: usize| format!("{i},{}\n", "x".repeat(150 + i % 7));
        f.queue(row(0).as_bytes());
        f.flush().expect("room");
        fs_.fill();
        // The file's last page fills; the append that needs the next fails.
        let mut rows = 1;
        let mut failed = false;
        while !failed && rows < 200 {
            f.queue(row(rows).as_bytes());
            rows += 1;
            failed = f.flush().is_err();
        }
        assert!(failed, "no append failed on a full disk");
        // What is on disk is whole rows only, and the failed one is held.
        let on_disk = fs::read_to_string(&path).expect("read");
        let whole: String = (0..rows - 1).map(row).collect();
        assert_eq!(on_disk, whole);
        assert_eq!(f.pending_bytes(), row(rows - 1).len());
        // More rows while failing: queued after it.
        for _ in 0..3 {
            f.queue(row(rows).as_bytes());
            rows += 1;
            assert!(f.flush().is_err());
        }
        assert_eq!(fs::read_to_string(&path).expect("read"), whole);
        fs_.unfill();
        f.flush().expect("space is back");
        assert_eq!(f.pending_bytes(), 0);
        assert_eq!(fs::read_to_string(&path).expect("read"), (0..rows).map(row).collect::<String>());
        // A reopened file continues after them.
        drop(f);
        let mut f = AppendFile::open(&path, false).expect("reopens");
        f.queue(row(rows).as_bytes());
        f.flush().expect("room");
        assert_eq!(fs::read_to_string(&path).expect("read"), (0..=rows).map(row).collect::<String>());
    }
}
