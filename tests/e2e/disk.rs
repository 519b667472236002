//! A run on a disk that fills up: a learner whose run directory is a tiny
//! `tmpfs`, filled by the test while it trains. Skipped, with the reason,
//! where this process may not mount one (mounting needs root).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::grpc::{SMALL, exits_within, signal, spawn_learner, start_actor_over, status, wait_for};
use crate::{run, scratch, stderr, stdout};

/// A `tmpfs` mounted at a directory; unmounted on drop.
struct Mounted(PathBuf);

impl Mounted {
    /// Mounts a `tmpfs` of `size` (`mount`'s syntax) at `at`, or says why
    /// it cannot.
    fn tmpfs(at: &Path, size: &str) -> Result<Mounted, String> {
        std::fs::create_dir_all(at).map_err(|e| e.to_string())?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .output()
            .map_err(|e| format!("no mount command: {e}"))?;
        if !out.status.success() {
            return Err(format!("cannot mount a tmpfs: {}", String::from_utf8_lossy(&out.stderr).trim()));
        }
        Ok(Mounted(at.to_path_buf()))
    }

    /// Takes every free page with the file `filler`.
    fn fill(&self) {
        let mut f = std::fs::File::create(self.0.join("filler")).expect("create filler");
        while f.write_all(&[0u8; 4096]).is_ok() {}
    }

    /// Frees them again.
    fn unfill(&self) {
        std::fs::remove_file(self.0.join("filler")).expect("remove filler");
    }
}

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Every file in `dir` verifies as a checkpoint, and nothing else is there.
fn all_verify(dir: &Path) {
    let out = run(&["checkpoints", "verify", dir.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    assert!(!stdout(&out).contains(".tmp"), "a temporary file is left: {}", stdout(&out));
}

#[test]
fn a_full_disk_is_reported_corrupts_nothing_recovers_and_stops_the_run_after_the_cap() {
    let dir = scratch("disk-full");
    let tiny = match Mounted::tmpfs(&dir.join("run"), "1m") {
        Ok(m) => m,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let config = dir.join("disk.toml");
    // A checkpoint every 3 updates; 8 failed attempts in a row stop the run.
    let text = SMALL.replace("checkpoint_every_steps = 2000", "checkpoint_every_steps = 3000");
    std::fs::write(&config, format!("{text}max_write_failures = 8\n")).expect("write config");
    let (mut learner, url) =
        spawn_learner("127.0.0.1:0", &dir, &["--steps", "100000000", "--config", config.to_str().expect("utf-8")]);
    let a0 = start_actor_over(&url, 0, "grpc");
    let a1 = start_actor_over(&url, 1, "grpc");
    let checkpoints = dir.join("run/checkpoints");
    let at = |s: &serde_json::Value, key: &str| s[key].as_u64().unwrap_or(0);
    wait_for("a checkpoint", || at(&status(&url), "latest_checkpoint_step") >= 3000);

    // The disk fills up: writes fail, training goes on.
    let before = at(&status(&url), "env_steps");
    tiny.fill();
    wait_for("failed writes", || {
        let s = status(&url);
        at(&s, "write_failures_in_a_row") >= 2 && at(&s, "write_failures_total") >= 3
    });
    // Hold the actors while looking, so the run does not reach the cap.
    signal(a0.0.id(), "STOP");
    signal(a1.0.id(), "STOP");
    let s = status(&url);
    assert!(at(&s, "env_steps") > before, "training stopped: {s}");
    assert!(s["last_write_error"].as_str().is_some_and(|e| e.contains("No space left on device")), "{s}");
    let stuck = at(&s, "latest_checkpoint_step");
    let text = stdout(&run(&["status", "--learner", &url]));
    assert!(text.contains("write failures") && text.contains("No space left"), "{text}");
    all_verify(&checkpoints);

    // Space comes back: checkpoints resume, and the held rows are written.
    tiny.unfill();
    signal(a0.0.id(), "CONT");
    signal(a1.0.id(), "CONT");
    wait_for("a new checkpoint", || {
        let s = status(&url);
        at(&s, "latest_checkpoint_step") > stuck && at(&s, "write_failures_in_a_row") == 0
    });
    all_verify(&checkpoints);

    // Full for good: the learner stops at the eighth failure in a row.
    tiny.fill();
    assert!(!exits_within(&mut learner, 120), "the learner went on despite the cap");
    let mut err = String::new();
    std::io::Read::read_to_string(&mut learner.0.stderr.take().expect("stderr"), &mut err).expect("stderr");
    assert!(err.contains("No space left") && err.contains("trying again at the next checkpoint"), "{err}");
    assert!(err.contains("written again after"), "no recovery logged: {err}");
    assert!(err.contains("run.max_write_failures = 8"), "{err}");
    all_verify(&checkpoints);
    // progress.csv holds each update once, in order, and no torn row.
    let progress = std::fs::read_to_string(dir.join("run/progress.csv")).expect("progress.csv");
    let steps: Vec<u64> = progress
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().and_then(|c| c.parse().ok()).unwrap_or_else(|| panic!("torn row {l:?}")))
        .collect();
    assert!(steps.len() >= 4, "{progress}");
    assert!(steps.windows(2).all(|w| w[1] == w[0] + 1000), "rows lost or doubled: {steps:?}");
    let columns = progress.lines().next().expect("header").split(',').count();
    assert!(progress.lines().all(|l| l.split(',').count() == columns), "a torn row:\n{progress}");
}
