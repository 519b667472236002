//! End-to-end tests: they run the real `eeac` binary as a user would.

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
mod progress;
mod recurrent;
mod shm;
mod stopped;
mod sweep;
mod tensorboard;
mod train;

use std::path::PathBuf;
use std::process::{Command, Output};

/// The `eeac` binary cargo built for these tests.
pub fn eeac() -> Command {
    Command::new(env!("CARGO_BIN_EXE_eeac"))
}

/// Runs `eeac` with `args` and returns its output.
pub fn run(args: &[&str]) -> Output {
    eeac().args(args).output().expect("the eeac binary starts")
}

/// A fresh scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("eeac-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir is writable");
    dir
}

/// Standard output as text.
pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Standard error as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}
