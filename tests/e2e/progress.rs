//! Progress without a terminal: with stderr going to a file (as under CI,
//! `nohup` or `kubectl logs`), the process launchers print a progress line
//! at the cadence `EEAC_PROGRESS_INTERVAL_S` sets, during the run and not
//! only at its end.

use std::fs::File;
use std::path::Path;
use std::process::Stdio;

use crate::{eeac, scratch};

/// Steps of the run: about a second of training in a debug build (at
/// ~100 k steps/s), several progress intervals.
const STEPS: u64 = 60_000;

/// Trains over `transport` with stderr in a file and returns that file's
/// text.
fn train_to_file(dir: &Path, transport: &str) -> String {
    let config = dir.join("tiny.toml");
    // The tiny configuration of `train.rs` (1000 steps per update), with
    // no checkpoint before the end.
    std::fs::write(&config, crate::train::tiny_toml(100_000)).expect("write config");
    let log = dir.join("stderr.txt");
    let status = eeac()
        .args(["train", "--transport", transport, "--steps", &STEPS.to_string(), "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.join("run"))
        .env("EEAC_PROGRESS_INTERVAL_S", "0.1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(File::create(&log).expect("log file"))
        .status()
        .expect("eeac runs");
    let text = std::fs::read_to_string(&log).expect("log written");
    assert!(status.success(), "{text}");
    text
}

/// The step counts of the progress lines (`step <n> / <total> ...`).
fn progress_steps(log: &str) -> Vec<u64> {
    log.lines()
        .filter_map(|l| l.strip_prefix("step "))
        .filter_map(|rest| rest.split_whitespace().next()?.parse().ok())
        .collect()
}

fn assert_progress_during_the_run(log: &str) {
    let steps = progress_steps(log);
    assert!(steps.len() >= 2, "fewer than two progress lines: {log}");
    assert!(steps.windows(2).all(|w| w[0] <= w[1]), "steps go backwards: {steps:?}");
    let during: Vec<u64> = steps.iter().copied().filter(|s| *s > 0 && *s < STEPS).collect();
    assert!(
        during.len() >= 2 && during.first() < during.last(),
        "want two lines with increasing step counts before the end: {steps:?}\n{log}"
    );
}

#[test]
fn train_over_shm_prints_progress_lines_without_a_terminal() {
    let dir = scratch("progress-shm");
    assert_progress_during_the_run(&train_to_file(&dir, "shm"));
}

#[test]
fn train_over_grpc_prints_progress_lines_without_a_terminal() {
    let dir = scratch("progress-grpc");
    assert_progress_during_the_run(&train_to_file(&dir, "grpc"));
}

#[test]
fn train_inproc_prints_progress_lines_without_a_terminal() {
    let dir = scratch("progress-inproc");
    assert_progress_during_the_run(&train_to_file(&dir, "inproc"));
}
