//! End-to-end tests: they run the real `eeac` binary as a user would; and
//! one check over the sources of every crate (`modules`).

mod appends;
mod best;
mod cluster;
mod disk;
mod docs;
mod errors;
mod eval;
mod export;
mod finished;
mod follow;
mod grpc;
mod load;
mod modules;
mod progress;
mod recurrent;
mod shm;
mod stopped;
mod sweep;
mod tensorboard;
mod train;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `eeac` binary cargo built for these tests.
pub fn eeac() -> Command {
    Command::new(env!("CARGO_BIN_EXE_eeac"))
}

/// Runs `eeac` with `args` and returns its output.
pub fn run(args: &[&str]) -> Output {
    eeac().args(args).output().expect("the eeac binary starts")
}

/// A scratch directory of one test, under the temporary directory: removed
/// when the test passes, kept (and its path printed) when it fails.
pub struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("the failed test's files are kept in {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A fresh scratch directory for one test (see [`Scratch`]).
pub fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("eeac-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir is writable");
    Scratch(dir)
}

/// Standard output as text.
pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Standard error as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}
