//! A run that has already reached its step count, resumed: the learner
//! says that the run is complete, waits for no actor, serves its
//! checkpoints while it lingers, and exits 0, rewriting nothing.

use std::time::{Duration, Instant};

use crate::grpc::{Proc, exits_within, spawn_learner, start_actor_over, start_learner, status};
use crate::{run, scratch, stderr, stdout};

/// The run's checkpoint files and their bytes, oldest first.
fn checkpoint_files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<_> = std::fs::read_dir(dir.join("run/checkpoints"))
        .expect("the run has checkpoints")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .map(|p| (p.file_name().expect("a file").to_string_lossy().into_owned(), std::fs::read(&p).expect("read")))
        .collect();
    files.sort();
    files
}

/// The learner's standard error, once it has exited.
fn learner_stderr(learner: &mut Proc) -> String {
    let mut err = String::new();
    std::io::Read::read_to_string(&mut learner.0.stderr.take().expect("stderr"), &mut err).expect("stderr");
    err
}

#[test]
fn a_finished_run_resumed_says_it_is_complete_serves_its_checkpoints_and_exits_0() {
    let dir = scratch("finished-resume");
    // A run of 4000 steps, trained to its end.
    let (mut learner, url) = start_learner(&dir, 4000, &[]);
    let mut actors = [start_actor_over(&url, 0, "grpc"), start_actor_over(&url, 1, "grpc")];
    assert!(exits_within(&mut learner, 120), "the first run did not finish");
    for a in &mut actors {
        assert!(exits_within(a, 30), "an actor of the first run failed");
    }
    let before = checkpoint_files(&dir);
    let (final_name, final_bytes) = before.last().expect("a final checkpoint").clone();
    assert_eq!(final_name, "step-000004000.safetensors");

    // Resumed without --linger-s: it says so and exits 0 at once, with no
    // actor anywhere.
    let started = Instant::now();
    let (mut resumed, _) = spawn_learner("127.0.0.1:0", &dir, &["--resume"]);
    assert!(exits_within(&mut resumed, 20), "the resumed finished run did not exit 0");
    let err = learner_stderr(&mut resumed);
    assert!(err.contains("the run is already complete: step 4000 of run.total_steps = 4000"), "{err}");
    assert!(!err.contains("waiting for actors"), "{err}");
    eprintln!(
        "resumed a finished run: exited 0 after {:.1} s, saying: {}",
        started.elapsed().as_secs_f64(),
        err.trim()
    );
    assert_eq!(checkpoint_files(&dir), before, "resuming a finished run changed its checkpoints");

    // Resumed to linger: it serves status and checkpoints, tells an actor
    // that training is over, and exits 0 when the linger ends.
    let (mut lingering, url) = spawn_learner("127.0.0.1:0", &dir, &["--resume", "--linger-s", "4"]);
    let started = Instant::now();
    let s = status(&url);
    assert_eq!((s["phase"].as_str(), s["env_steps"].as_u64()), (Some("finished"), Some(4000)), "{s}");
    assert_eq!(s["latest_checkpoint_step"].as_u64(), Some(4000), "{s}");
    let pulled = dir.join("pulled.safetensors");
    let out =
        run(&["checkpoints", "pull", "--learner", &url, "--step", "latest", "-o", pulled.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(std::fs::read(&pulled).expect("the pulled file"), final_bytes, "the pulled checkpoint differs");
    let list = run(&["checkpoints", "list", "--learner", &url]);
    assert!(list.status.success() && stdout(&list).contains("4000"), "{}", stdout(&list));
    let mut late = start_actor_over(&url, 0, "grpc");
    assert!(exits_within(&mut late, 20), "an actor of a finished run did not exit 0");
    assert!(exits_within(&mut lingering, 30), "the lingering learner did not exit 0");
    let lingered = started.elapsed();
    assert!(lingered >= Duration::from_secs(3), "it exited after {lingered:?}, before its linger");
    let err = learner_stderr(&mut lingering);
    assert!(err.contains("the run is already complete") && err.contains("serving its checkpoints for 4 s"), "{err}");
    assert_eq!(checkpoint_files(&dir), before, "lingering on a finished run changed its checkpoints");
}
