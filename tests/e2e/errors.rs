//! Error messages from the outside: each layer adds its context once, so
//! no cause is printed twice.

use crate::{run, scratch, stderr};

/// How often `needle` occurs in `haystack`.
fn count(haystack: &str, needle: &str) -> usize {
    haystack.matches(needle).count()
}

#[test]
fn status_against_a_closed_port_names_each_cause_once() {
    // Port 1 is privileged and nothing listens on it: the connection is
    // refused at once.
    let out = run(&["status", "--learner", "http://127.0.0.1:1"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("cannot reach the learner at http://127.0.0.1:1"), "{err}");
    assert!(err.contains("Connection refused") || err.contains("connection refused"), "{err}");
    for cause in ["cannot reach the learner", "transport error", "tcp connect error", "onnection refused"] {
        assert!(count(&err, cause) <= 1, "`{cause}` appears more than once: {err}");
    }
}

#[test]
fn a_corrupt_checkpoint_names_the_file_and_the_cause_once() {
    let dir = scratch("errors-corrupt");
    let run_dir = dir.join("run");
    let config = dir.join("tiny.toml");
    std::fs::write(
        &config,
        "[ppo]\nnum_steps = 250\n[task]\nep_episode_s = 0.25\n[run]\nactors = 1\nenvs_per_actor = 2\n",
    )
    .expect("write config");
    let trained = run(&[
        "train",
        "--quiet",
        "--transport",
        "inproc",
        "--steps",
        "500",
        "--config",
        config.to_str().expect("utf-8"),
        "--out",
        run_dir.to_str().expect("utf-8"),
    ]);
    assert!(trained.status.success(), "{}", stderr(&trained));
    let good = run_dir.join("checkpoints/step-000000500.safetensors");
    let mut bytes = std::fs::read(&good).expect("checkpoint written");
    // Flip one bit near the end, inside the tensor data the digest covers.
    let at = bytes.len() - 10;
    bytes[at] ^= 1;
    let corrupt = dir.join("corrupt.safetensors");
    std::fs::write(&corrupt, bytes).expect("write corrupt copy");
    let out = run(&["eval", "--controller", corrupt.to_str().expect("utf-8"), "--episodes", "1"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("checksum mismatch"), "{err}");
    for cause in ["invalid checkpoint", "corrupt.safetensors", "checksum mismatch"] {
        assert_eq!(count(&err, cause), 1, "`{cause}` should appear exactly once: {err}");
    }
}
