//! Checkpoints on disk: atomic writes, listing, verified loads.
//!
//! A checkpoint is written to a hidden temporary file in the same
//! directory, flushed to disk (`fsync`), renamed over its final name and the
//! directory entry flushed, so a crash leaves either the old set of files or
//! the new one, never a torn file under a checkpoint's name. Loads verify the
//! digest (see `eeac_common::checkpoint`); [`latest_valid`] skips corrupt
//! files with a warning instead of failing the run.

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Learner;
    use eeac_common::Config;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("eeac-store-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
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
        fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn missing_directory_has_no_checkpoints() {
        assert!(list(&scratch("missing")).expect("lists").is_empty());
        assert!(latest_valid(&scratch("missing")).expect("lists").is_none());
    }
}
