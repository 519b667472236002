//! A stopped (`SIGSTOP`), not killed, actor: its connection and its
//! shared-memory node stay alive, so nothing tells the learner it is gone.
//! A sync run leaves it out after the straggler deadline, trains on with the
//! other actor, and takes it back once it is continued (`SIGCONT`), over
//! both data planes.

use std::time::{Duration, Instant};

use crate::grpc::{SMALL, exits_within, signal, spawn_learner, start_actor_logged, status, wait_for};
use crate::scratch;

/// Actor `id`'s row of a status.
fn actor(s: &serde_json::Value, id: u64) -> serde_json::Value {
    s["actors"].as_array().and_then(|a| a.iter().find(|x| x["id"] == id).cloned()).unwrap_or_default()
}

/// Stops actor 1 of 2 over `transport`, checks it is left out while
/// training goes on, continues it and checks it is taken back. With
/// `keepalive`, the learner pings every 0.5 s and gives up on a connection
/// after 1 s without an answer: the stopped gRPC actor is disconnected, and
/// once continued it reconnects.
fn a_stopped_actor_is_left_out_and_taken_back(transport: &str, keepalive: bool) {
    let dir = scratch(&format!("stopped-{transport}-{keepalive}"));
    let config = dir.join("stopped.toml");
    // A 2 s straggler deadline keeps the test short; each update is 1000
    // steps (2 actors x 2 envs x 250), 500 per actor.
    let deadline_s = 2.0;
    std::fs::write(
        &config,
        SMALL.replace("straggler_deadline_s = 20.0", &format!("straggler_deadline_s = {deadline_s}")),
    )
    .expect("write config");
    let total = 600_000u64;
    let mut args =
        vec!["--steps".to_owned(), total.to_string(), "--config".into(), config.to_str().expect("utf-8").into()];
    if keepalive {
        args.extend(["--keepalive-s", "0.5", "--keepalive-timeout-s", "1"].map(str::to_owned));
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (mut learner, url) = spawn_learner("127.0.0.1:0", &dir, &args);
    let _a0 = start_actor_logged(&url, 0, transport, &dir.join("actor-0.log"));
    let log = dir.join("actor-1.log");
    let a1 = start_actor_logged(&url, 1, transport, &log);
    // The stopped actor's log, for the failure messages.
    let said = || std::fs::read_to_string(&log).unwrap_or_default();
    wait_for("training with both actors", || status(&url)["env_steps"].as_u64().unwrap_or(0) >= 3000);
    assert_eq!(actor(&status(&url), 1)["transport"], transport);

    signal(a1.0.id(), "STOP");
    let stopped = Instant::now();
    if keepalive {
        // Its connection closes before the straggler deadline: it is no
        // longer waited for because it is gone.
        wait_for("the stopped actor's connection closed", || actor(&status(&url), 1)["connected"] == false);
    } else {
        wait_for("actor 1 left out", || actor(&status(&url), 1)["left_out"] == true);
        assert!(
            stopped.elapsed() >= Duration::from_secs_f64(deadline_s * 0.9),
            "left out before the straggler deadline ({:?})",
            stopped.elapsed()
        );
    }
    // Training goes on with actor 0 alone, and no longer waits for actor 1
    // (an update that waited would take the 2 s deadline: 4 updates would
    // take 8 s).
    let s = status(&url);
    let (steps, frozen) = (s["env_steps"].as_u64().expect("steps"), actor(&s, 1)["steps"].as_u64().expect("steps"));
    let went_on = Instant::now();
    wait_for("training to continue without actor 1", || {
        status(&url)["env_steps"].as_u64().unwrap_or(0) >= steps + 2000
    });
    assert!(went_on.elapsed() < Duration::from_secs_f64(4.0 * deadline_s), "updates still wait for the stopped actor");
    let s = status(&url);
    let a = actor(&s, 1);
    if keepalive {
        assert_eq!(a["connected"], false, "{s}");
    } else {
        // Its connection or node is still there: left out, not gone.
        assert_eq!((a["left_out"].clone(), a["connected"].clone()), (true.into(), true.into()), "{s}\n{}", said());
    }
    assert_eq!(a["steps"].as_u64(), Some(frozen), "a stopped actor's steps moved: {s}");
    let quiet_s = if keepalive { 1.0 } else { deadline_s };
    assert!(a["last_seen_s_ago"].as_f64().is_some_and(|t| t >= quiet_s), "{s}");
    assert!(actor(&s, 0)["steps"].as_u64() > Some(frozen), "{s}");

    // Continued, it is waited for again and contributes to every update.
    signal(a1.0.id(), "CONT");
    wait_for("actor 1 taken back", || {
        let a = actor(&status(&url), 1);
        a["left_out"] == false && a["connected"] == true && a["steps"].as_u64() > Some(frozen)
    });
    // Without keepalive pings it kept its session: the stop interrupted its wait for parameters
    // (signal(7): such waits fail with EINTR after a stop and continue),
    // which is a wake-up, not the end of the session.
    // With the pings timing out, the session ends by design, and the actor
    // says so without blaming TLS: it had registered over this very URL.
    if keepalive {
        assert!(said().contains("session ended"), "no word of the lost session:\n{}", said());
        assert!(!said().contains("https://"), "a TLS hint for a lost connection:\n{}", said());
    } else {
        assert!(!said().contains("session ended"), "the stopped actor lost its session:\n{}", said());
    }
    let s = status(&url);
    let (updates, back) = (s["updates"].as_u64().expect("updates"), actor(&s, 1)["steps"].as_u64().expect("steps"));
    wait_for("4 updates with actor 1", || status(&url)["updates"].as_u64().unwrap_or(0) >= updates + 4);
    let s = status(&url);
    let a = actor(&s, 1);
    assert_eq!((a["left_out"].clone(), a["connected"].clone()), (false.into(), true.into()), "{s}\n{}", said());
    // At most one of its chunks after the pause can be stale; the others
    // were of the current version.
    assert!(a["steps"].as_u64().expect("steps") >= back + 3 * 500, "actor 1 is not contributing: {s}\n{}", said());
    assert!(exits_within(&mut learner, 180), "the run did not finish");
    let rows = std::fs::read_to_string(dir.join("run/progress.csv")).expect("progress");
    let last: u64 = rows.lines().last().and_then(|r| r.split(',').next()?.parse().ok()).expect("a last row");
    assert!(last >= total, "the run stopped at step {last}");
    assert!(dir.join(format!("run/checkpoints/step-{last:09}.safetensors")).exists(), "no final checkpoint");
}

#[test]
fn a_stopped_grpc_actor_is_left_out_and_taken_back_after_sigcont() {
    a_stopped_actor_is_left_out_and_taken_back("grpc", false);
}

#[test]
fn a_stopped_grpc_actor_whose_pings_time_out_is_disconnected_and_rejoins_after_sigcont() {
    a_stopped_actor_is_left_out_and_taken_back("grpc", true);
}

#[test]
fn a_stopped_shm_actor_is_left_out_and_taken_back_after_sigcont() {
    a_stopped_actor_is_left_out_and_taken_back("shm", false);
}
