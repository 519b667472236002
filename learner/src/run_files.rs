//! The files the training loop writes as it goes — the checkpoints,
//! `progress.csv` and the TensorBoard event file — and what a failed write
//! (a full disk, EIO, a permission taken away) does to the run.
//!
//! * **A checkpoint** that cannot be written leaves no temporary file and
//!   the earlier checkpoints as they were ([`crate::store::write_atomic`]);
//!   training goes on, and the next checkpoint boundary writes the state of
//!   that moment (the failed step is not written later).
//! * **An append** to `progress.csv` or the event file that fails is cut
//!   back off ([`crate::store::AppendFile`]) and held in memory with every
//!   row after it; the file is tried again at the next checkpoint boundary,
//!   and the held rows go out in order, each once. While a file is failing
//!   it is tried only there, so every file gets one attempt per checkpoint
//!   interval.
//! * **The cap.** Each file counts its failed attempts in a row; one that
//!   succeeds resets its count. When one count reaches
//!   `run.max_write_failures` the loop stops with
//!   [`LearnerError::TooManyWriteFailures`]. The counts are separate so that
//!   a healthy `progress.csv` cannot hide checkpoints that keep failing on
//!   another disk.
//!
//! Every failure and every recovery is logged, and [`WriteFailures`] (in
//! each [`crate::driver::UpdateReport`]) carries the counts to the status
//! and the metrics. Appends follow [`store::append_lines`]: each row goes to
//! the OS in one write, `progress.csv` is flushed to the disk (`fdatasync`)
//! at every checkpoint, and a torn last line left by an interrupted append
//! is cut off when the file is opened again. An error the disk reports only
//! on that flush is logged, not counted.

use std::fs;
use std::path::{Path, PathBuf};

use eeac_common::checkpoint::Checkpoint;

use crate::error::{LearnerError, Result};
use crate::store::{self, AppendFile};
use crate::tensorboard::EventWriter;

/// Write failures so far, for the status and the metrics.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct WriteFailures {
    /// The longest current run of failed attempts of one file (0: every
    /// file's last attempt succeeded).
    pub in_a_row: u32,
    /// Failed attempts since the learner started.
    pub total: u64,
    /// The newest failure's message (empty: none yet).
    pub last_error: String,
}

/// The files written while training.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Checkpoint,
    Progress,
    Events,
}

impl Kind {
    /// What the log and errors call it.
    fn name(self) -> &'static str {
        match self {
            Kind::Checkpoint => "checkpoints",
            Kind::Progress => "progress.csv",
            Kind::Events => "TensorBoard events",
        }
    }
}

/// The run directory's files, open for the loop.
#[derive(Debug)]
pub struct RunFiles {
    /// `checkpoints/`.
    checkpoints: PathBuf,
    /// `progress.csv`.
    progress: AppendFile,
    /// Rows queued in `progress` and not yet written.
    held_rows: usize,
    /// The event file under `tb/`.
    events: EventWriter,
    /// `run.max_write_failures`.
    limit: u32,
    /// Failed attempts in a row, by [`Kind`] (in declaration order).
    in_a_row: [u32; 3],
    /// Whether each [`Kind`] was tried in this update already (one attempt
    /// per file and update at most).
    tried: [bool; 3],
    /// Failed attempts in all.
    total: u64,
    /// The newest failure's message.
    last_error: String,
}

impl RunFiles {
    /// Creates `checkpoints/` and `tb/` under `out`, opens `progress.csv`
    /// (writing its header if it is new) and a new event file. Failing
    /// here, before anything is trained, is an error.
    pub fn open(out: &Path, header: &str, limit: u32) -> Result<RunFiles> {
        let checkpoints = out.join("checkpoints");
        fs::create_dir_all(&checkpoints).map_err(LearnerError::io("cannot create", &checkpoints))?;
        let path = out.join("progress.csv");
        let new_file = !path.exists();
        store::cut_torn_line(&path)?;
        let mut progress = AppendFile::open(&path, false)?;
        if new_file {
            progress.queue(format!("{header}\n").as_bytes());
            progress.flush()?;
        }
        let events = EventWriter::create(&out.join("tb"))?;
        Ok(RunFiles {
            checkpoints,
            progress,
            held_rows: 0,
            events,
            limit,
            in_a_row: [0; 3],
            tried: [false; 3],
            total: 0,
            last_error: String::new(),
        })
    }

    /// Appends one `progress.csv` row (without its newline) and its
    /// TensorBoard scalars at `step`. A file that is failing only queues
    /// them (see the module docs). Errs only when a file reaches the cap.
    pub fn log(&mut self, row: &str, step: u64, scalars: &[(&str, f64)]) -> Result<()> {
        self.tried = [false; 3];
        self.progress.queue(format!("{row}\n").as_bytes());
        self.held_rows += 1;
        self.events.queue_scalars(step, scalars);
        if self.failing(Kind::Progress) == 0 {
            self.flush_progress()?;
        }
        if self.failing(Kind::Events) == 0 {
            self.flush_events()?;
        }
        Ok(())
    }

    /// At a checkpoint boundary, after [`RunFiles::log`]: tries the
    /// failing appends again (unless `log` just did), then writes
    /// `checkpoint`. Returns its path, or `None` if it could not be
    /// written (counted and logged). Errs only when a file reaches the cap.
    pub fn checkpoint(&mut self, checkpoint: &Checkpoint) -> Result<Option<PathBuf>> {
        if self.failing(Kind::Progress) > 0 && !self.tried[Kind::Progress as usize] {
            self.flush_progress()?;
        }
        if self.failing(Kind::Events) > 0 && !self.tried[Kind::Events as usize] {
            self.flush_events()?;
        }
        if self.failing(Kind::Progress) == 0 {
            // The rows so far reach the disk with the checkpoint
            // ([`store::append_lines`]); a failure here leaves them with the OS.
            if let Err(e) = self.progress.sync() {
                tracing::warn!("{e}");
            }
        }
        let step = checkpoint.meta.step;
        let written = store::write_atomic(&self.checkpoints, checkpoint);
        // The update is over: the next call may try every file again.
        self.tried = [false; 3];
        self.attempt(
            Kind::Checkpoint,
            written,
            &format!("the checkpoint at step {step} was not written (the earlier ones are intact)"),
        )
    }

    /// At the end of the loop, however it ends: one last try of the
    /// failing appends; what still cannot be written is lost, and logged as
    /// such.
    fn finish(&mut self) {
        if self.progress.flush().is_err() {
            tracing::error!(
                "{} of {} could not be written and are lost",
                rows(self.held_rows),
                self.progress.path().display()
            );
        }
        if self.events.flush().is_err() {
            tracing::error!("the last events of {} could not be written and are lost", self.events.path().display());
        }
    }

    /// The counts so far.
    pub fn failures(&self) -> WriteFailures {
        WriteFailures {
            in_a_row: self.in_a_row.iter().copied().max().unwrap_or(0),
            total: self.total,
            last_error: self.last_error.clone(),
        }
    }

    /// Failed attempts in a row of `kind`.
    fn failing(&self, kind: Kind) -> u32 {
        self.in_a_row[kind as usize]
    }

    fn flush_progress(&mut self) -> Result<()> {
        let flushed = self.progress.flush();
        let held = format!("{} held in memory", rows(self.held_rows));
        if self.attempt(Kind::Progress, flushed, &held)?.is_some() {
            self.held_rows = 0;
        }
        Ok(())
    }

    fn flush_events(&mut self) -> Result<()> {
        let flushed = self.events.flush();
        self.attempt(Kind::Events, flushed, "the events held in memory").map(|_| ())
    }

    /// Counts and logs one write attempt of `kind`; `lost` says what a
    /// failure leaves undone. `Ok(None)` for a failure under the cap.
    fn attempt<T>(&mut self, kind: Kind, result: Result<T>, lost: &str) -> Result<Option<T>> {
        self.tried[kind as usize] = true;
        let count = &mut self.in_a_row[kind as usize];
        match result {
            Ok(value) => {
                if *count > 0 {
                    tracing::warn!("{}: written again after {} failed attempts", kind.name(), *count);
                    *count = 0;
                }
                Ok(Some(value))
            }
            Err(e) => {
                *count += 1;
                self.total += 1;
                self.last_error = e.to_string();
                if *count >= self.limit {
                    return Err(LearnerError::TooManyWriteFailures {
                        what: kind.name(),
                        failures: *count,
                        last: self.last_error.clone(),
                    });
                }
                tracing::error!(
                    "{}: {e}; {lost}, trying again at the next checkpoint (failure {} in a row; the learner \
                     stops at run.max_write_failures = {})",
                    kind.name(),
                    *count,
                    self.limit
                );
                Ok(None)
            }
        }
    }
}

/// "1 row", "2 rows".
fn rows(n: usize) -> String {
    format!("{n} {}", if n == 1 { "row" } else { "rows" })
}

impl Drop for RunFiles {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Learner;
    use crate::store::tiny_fs::TinyFs;
    use crate::tensorboard::{self, Event};
    use eeac_common::Config;
    use prost::Message;

    fn row(i: u64) -> String {
        format!("{i},{}", "7".repeat(120))
    }

    /// Logs rows from `*next` on until both appends have failed once.
    fn log_until_both_fail(files: &mut RunFiles, next: &mut u64) {
        let before = files.failures().total;
        while files.failures().total < before + 2 {
            assert!(*next < 10_000, "the appends never failed");
            files.log(&row(*next), *next, &[("a", *next as f64), ("b", 1.0)]).expect("under the cap");
            *next += 1;
        }
    }

    #[test]
    fn failed_writes_are_counted_retried_at_checkpoints_lose_no_row_and_stop_the_run_at_the_cap() {
        let Some(fs_) = TinyFs::or_skip("run-files") else { return };
        let out = fs_.path();
        let mut files = RunFiles::open(out, "step,x", 3).expect("opens");
        let mut checkpoint = Learner::new(&Config::default()).checkpoint("t");
        let mut next = 1;
        files.log(&row(next), next, &[("a", 1.0)]).expect("room");
        next += 1;
        checkpoint.meta.step = 1;
        assert!(files.checkpoint(&checkpoint).expect("room").is_some());
        assert_eq!(files.failures(), WriteFailures::default());

        fs_.fill();
        log_until_both_fail(&mut files, &mut next);
        assert_eq!((files.failures().in_a_row, files.failures().total), (1, 2));
        assert!(files.failures().last_error.contains("No space left on device"), "{:?}", files.failures());
        // A failing file is not tried at every update...
        for _ in 0..5 {
            files.log(&row(next), next, &[("a", next as f64)]).expect("under the cap");
            next += 1;
        }
        assert_eq!(files.failures().total, 2);
        // ...but at the checkpoint, which fails too.
        checkpoint.meta.step = 2;
        assert!(files.checkpoint(&checkpoint).expect("under the cap").is_none());
        assert_eq!((files.failures().in_a_row, files.failures().total), (2, 5));
        let checkpoints = out.join("checkpoints");
        assert_eq!(fs::read_dir(&checkpoints).expect("dir").count(), 1, "no temporary file, the first is kept");

        // Space comes back: every held row is written, each once, in order.
        fs_.unfill();
        checkpoint.meta.step = 3;
        assert!(files.checkpoint(&checkpoint).expect("room").is_some());
        assert_eq!((files.failures().in_a_row, files.failures().total), (0, 5));
        let text = fs::read_to_string(out.join("progress.csv")).expect("read");
        let want: String = std::iter::once("step,x".to_owned()).chain((1..next).map(row)).map(|r| r + "\n").collect();
        assert_eq!(text, want);
        let bytes = fs::read(files.events.path()).expect("read");
        let steps: Vec<i64> = tensorboard::read_records(&bytes)
            .expect("whole records")
            .iter()
            .map(|r| Event::decode(*r).expect("event").step)
            .collect();
        assert_eq!(steps, (0..next as i64).collect::<Vec<_>>(), "the version event, then each row once");

        // A disk that stays full stops the run at the third failure in a row.
        fs_.fill();
        log_until_both_fail(&mut files, &mut next);
        checkpoint.meta.step = 4;
        let total = files.failures().total;
        assert!(files.checkpoint(&checkpoint).expect("second failure").is_none());
        // The append that failed in this very update is not tried twice.
        assert_eq!(files.failures().total, total + 2);
        let err = files.checkpoint(&checkpoint).expect_err("the third failure in a row");
        assert!(matches!(err, LearnerError::TooManyWriteFailures { failures: 3, .. }), "{err}");
        let text = err.to_string();
        assert!(text.contains("run.max_write_failures = 3") && text.contains("No space left"), "{text}");
    }
}
