//! Following a run: `WatchCheckpoints` from a raw gRPC client, and
//! `eeac follow` (and its other spelling, `eeac eval --follow`) against a
//! real learner with real actor processes, its rows checked against
//! `eeac report` on the same run directory.

use std::path::Path;
use std::process::Stdio;

use eeac_proto::v1;
use tonic::metadata::MetadataValue;

use crate::grpc::{Proc, client, exits_within, start_actor_over, start_learner, wait_for};
use crate::{eeac, run, scratch, stderr};

/// Evaluation flags shared by the follower and the report it is compared
/// with.
const EVAL: [&str; 4] = ["--episodes", "2", "--seed", "7"];

/// Starts `eeac follow` into `out`.
fn start_follower(url: &str, out: &Path, extra: &[&str]) -> Proc {
    Proc(
        eeac()
            .args(["follow", "--learner", url, "--out"])
            .arg(out)
            .args(EVAL)
            .args(extra)
            .env("EEAC_PROGRESS_INTERVAL_S", "0.5")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("follower starts"),
    )
}

/// The steps of the checkpoint files in `dir`, oldest first.
fn checkpoint_steps(dir: &Path) -> Vec<u64> {
    let mut steps: Vec<u64> = std::fs::read_dir(dir)
        .expect("checkpoint dir")
        .filter_map(|e| eeac_common::checkpoint::step_of_file_name(e.ok()?.file_name().to_str()?))
        .collect();
    steps.sort();
    steps
}

/// The steps of the rows of a `checkpoints.csv`.
fn csv_steps(path: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines().skip(1).map(|l| l.split(',').nth(1).expect("step column").parse().expect("a step")).collect()
}

/// `eeac report` on `run_dir` with the follower's flags; its
/// `checkpoints.csv`.
fn report_csv(run_dir: &Path, out: &Path) -> String {
    let mut args = vec!["report", "--run", run_dir.to_str().expect("utf-8"), "--out", out.to_str().expect("utf-8")];
    args.extend_from_slice(&EVAL);
    let done = run(&args);
    assert!(done.status.success(), "{}", stderr(&done));
    std::fs::read_to_string(out.join("checkpoints.csv")).expect("report csv")
}

fn stderr_of(p: &mut Proc) -> String {
    let mut text = String::new();
    if let Some(mut e) = p.0.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut text);
    }
    text
}

#[test]
fn a_follower_started_after_the_first_checkpoint_matches_eeac_report_bit_for_bit() {
    let dir = scratch("follow-late");
    let (mut learner, url) = start_learner(&dir, 30_000, &[]);
    let _a0 = start_actor_over(&url, 0, "grpc");
    let _a1 = start_actor_over(&url, 1, "grpc");
    let ckpts = dir.join("run/checkpoints");
    wait_for("the first checkpoint", || ckpts.join("step-000002000.safetensors").exists());
    let evals = dir.join("evals/late");
    let mut follower = start_follower(&url, &evals, &["--plot-every", "4"]);
    assert!(exits_within(&mut follower, 180), "the follower failed: {}", stderr_of(&mut follower));
    let log = stderr_of(&mut follower);
    // The learner waited for the follower, and leaves once it is gone.
    assert!(exits_within(&mut learner, 30), "the learner failed");

    let steps = checkpoint_steps(&ckpts);
    assert_eq!(steps, (1..=15).map(|i| i * 2000).collect::<Vec<u64>>());
    assert_eq!(csv_steps(&evals.join("checkpoints.csv")), steps, "one row per checkpoint, in order");
    let ours = std::fs::read_to_string(evals.join("checkpoints.csv")).expect("csv");
    assert_eq!(ours, report_csv(&dir.join("run"), &dir.join("report")), "the follower's rows are the report's");
    for f in ["fig7.png", "fig7.svg", "fig8.png", "fig8.svg", "pid.csv", "run_end.json"] {
        assert!(evals.join(f).exists(), "{f} missing");
    }
    // The downloads are the learner's files.
    for s in &steps {
        let name = eeac_common::checkpoint::file_name(*s);
        assert_eq!(std::fs::read(evals.join("checkpoints").join(&name)).ok(), std::fs::read(ckpts.join(&name)).ok());
    }
    assert!(log.contains("evaluated step 30000") && log.contains("the run is complete"), "{log}");

    // A finished evaluation restarted, by the other spelling, does nothing
    // more.
    let again = run(&[
        "eval",
        "--follow",
        "--learner",
        &url,
        "--out",
        evals.to_str().expect("utf-8"),
        "--episodes",
        "2",
        "--seed",
        "7",
    ]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert_eq!(std::fs::read_to_string(evals.join("checkpoints.csv")).expect("csv"), ours);
}

#[test]
fn a_follower_killed_mid_run_and_restarted_loses_and_repeats_no_row() {
    let dir = scratch("follow-kill");
    // The learner lingers so the restarted follower still finds it.
    let (_learner, url) = start_learner(&dir, 40_000, &["--linger-s", "120"]);
    let _a0 = start_actor_over(&url, 0, "grpc");
    let _a1 = start_actor_over(&url, 1, "grpc");
    let evals = dir.join("evals/killed");
    let mut follower = start_follower(&url, &evals, &[]);
    wait_for("three evaluated checkpoints", || csv_steps(&evals.join("checkpoints.csv")).len() >= 3);
    follower.0.kill().expect("kill -9");
    let _ = follower.0.wait();
    let before = csv_steps(&evals.join("checkpoints.csv"));
    assert!(before.len() >= 3 && before.windows(2).all(|w| w[0] < w[1]), "{before:?}");

    // Other flags on the same directory, by either spelling, are refused
    // and change nothing.
    let other = run(&["eval", "--follow", "--learner", &url, "--out", evals.to_str().expect("utf-8"), "--seed", "8"]);
    assert!(!other.status.success());
    assert!(stderr(&other).contains("give the same flags"), "{}", stderr(&other));
    assert_eq!(csv_steps(&evals.join("checkpoints.csv")), before);
    let other = run(&["follow", "--learner", &url, "--out", evals.to_str().expect("utf-8"), "--seed", "8"]);
    assert!(!other.status.success() && stderr(&other).contains("give the same flags"), "{}", stderr(&other));
    assert_eq!(csv_steps(&evals.join("checkpoints.csv")), before);

    let mut restarted = start_follower(&url, &evals, &[]);
    assert!(exits_within(&mut restarted, 180), "the restarted follower failed: {}", stderr_of(&mut restarted));
    let log = stderr_of(&mut restarted);
    assert!(log.contains(&format!("{} checkpoints evaluated already", before.len())), "{log}");
    let steps = checkpoint_steps(&dir.join("run/checkpoints"));
    assert_eq!(steps.len(), 20);
    assert_eq!(csv_steps(&evals.join("checkpoints.csv")), steps, "every checkpoint once, in order");
    let ours = std::fs::read_to_string(evals.join("checkpoints.csv")).expect("csv");
    assert_eq!(ours, report_csv(&dir.join("run"), &dir.join("report")));
}

#[test]
fn eval_follow_is_eeac_follow_by_another_name() {
    let dir = scratch("follow-spelling");
    // A directory started with seed 7: both spellings refuse seed 8 the
    // same way, before reaching for the learner (nothing listens there).
    let out = dir.join("evals");
    std::fs::create_dir_all(&out).expect("create");
    let settings = r#"{"run_id":"r","suite":"ep","episodes":20,"seed":7,"actuator_noise":null}"#;
    std::fs::write(out.join("follow.json"), settings).expect("write");
    let out = out.to_str().expect("utf-8");
    let learner = "http://127.0.0.1:9";
    let new = run(&["follow", "--learner", learner, "--out", out, "--seed", "8"]);
    let old = run(&["eval", "--follow", "--learner", learner, "--out", out, "--seed", "8"]);
    assert!(!new.status.success() && !old.status.success());
    assert!(stderr(&new).contains("was started with ep 20 episodes, seed 7"), "{}", stderr(&new));
    assert_eq!(stderr(&new), stderr(&old));
    // The old spelling keeps its own checks; the new one needs its two
    // flags.
    let lone = run(&["eval", "--follow", "--out", out]);
    assert!(!lone.status.success() && stderr(&lone).contains("--learner"), "{}", stderr(&lone));
    let lone = run(&["follow", "--out", out]);
    assert!(!lone.status.success() && stderr(&lone).contains("--learner"), "{}", stderr(&lone));
    assert_eq!(std::fs::read_to_string(dir.join("evals/follow.json")).expect("kept"), settings);
}

/// A bearer token as gRPC metadata.
fn bearer(token: &str) -> MetadataValue<tonic::metadata::Ascii> {
    format!("Bearer {token}").parse().expect("ascii")
}

/// Subscribes with `token` after `after`; collects the events up to the
/// run's end.
async fn watch_all(url: &str, token: &str, after: u64) -> (Vec<v1::CheckpointInfo>, v1::RunEnd) {
    let mut c = client(url).await;
    let mut request = tonic::Request::new(v1::WatchCheckpointsRequest { after_step: after });
    request.metadata_mut().insert("authorization", bearer(token));
    let mut stream = c.watch_checkpoints(request).await.expect("subscribed").into_inner();
    let mut seen = Vec::new();
    loop {
        let next = tokio::time::timeout(std::time::Duration::from_secs(90), stream.message());
        let event =
            next.await.expect("an event within 90 s").expect("stream").expect("the stream is open until the end");
        assert_eq!(event.run_id, "run");
        match event.event.expect("an event") {
            v1::checkpoint_event::Event::Checkpoint(c) => seen.push(c),
            v1::checkpoint_event::Event::RunEnd(end) => return (seen, end),
        }
    }
}

#[test]
fn watch_checkpoints_sends_the_backlog_then_live_ones_then_the_end_and_needs_the_token() {
    let dir = scratch("follow-watch");
    let (mut learner, url) = start_learner(&dir, 8000, &["--auth-token", "s3cret", "--linger-s", "60"]);
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
    // Without the token: refused, like every other call.
    let refused = rt.block_on(async {
        let mut c = client(&url).await;
        c.watch_checkpoints(v1::WatchCheckpointsRequest { after_step: 0 }).await.map(|_| ())
    });
    assert_eq!(refused.expect_err("refused").code(), tonic::Code::Unauthenticated);

    // Subscribed before training starts: every checkpoint arrives live.
    let live = {
        let url = url.clone();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
            rt.block_on(watch_all(&url, "s3cret", 0))
        })
    };
    std::thread::sleep(std::time::Duration::from_millis(300));
    let actor = |id: &str| {
        Proc(
            eeac()
                .args(["actor", "--learner", &url, "--id", id, "--quiet", "--auth-token", "s3cret"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("actor starts"),
        )
    };
    let _actors = (actor("0"), actor("1"));
    let (seen, end) = live.join().expect("the live subscriber");
    let steps: Vec<u64> = seen.iter().map(|c| c.step).collect();
    assert_eq!(steps, [2000, 4000, 6000, 8000], "each once, in order (the final checkpoint is the 8000 one)");
    assert_eq!((end.final_step, end.completed), (8000, true));
    for (i, c) in seen.iter().enumerate() {
        let bytes = std::fs::read(dir.join("run/checkpoints").join(&c.name)).expect("the named file");
        assert_eq!(c.size_bytes, bytes.len() as u64);
        assert_eq!(c.sha256, eeac_learner::service::sha256_hex(&bytes));
        let meta = eeac_common::checkpoint::Checkpoint::from_bytes(&bytes).expect("verifies").meta;
        assert_eq!(c.policy_version, meta.policy_version);
        assert_eq!(c.policy_version, 2 * (i as u64 + 1), "one version per 1000-step update");
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock").as_secs_f64();
        assert!(c.written_unix_s > now - 120.0 && c.written_unix_s <= now + 1.0, "{}", c.written_unix_s);
    }

    // After the run, while the learner lingers: the backlog after a step.
    wait_for("the run to finish", || {
        let out = run(&["status", "--learner", &url, "--json", "--auth-token", "s3cret"]);
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("\"phase\":\"finished\"")
    });
    let (late, end) = rt.block_on(watch_all(&url, "s3cret", 4000));
    assert_eq!(late.iter().map(|c| c.step).collect::<Vec<_>>(), [6000, 8000]);
    assert_eq!(late[..], seen[2..], "the same announcements");
    assert!(end.completed);
    // A follower that connects now still gets every checkpoint; without the
    // token it stops at once with the reason.
    let evals = dir.join("evals/after");
    let denied = run(&["eval", "--follow", "--learner", &url, "--out", evals.to_str().expect("utf-8")]);
    assert!(!denied.status.success() && stderr(&denied).contains("auth"), "{}", stderr(&denied));
    let mut follower = start_follower(&url, &evals, &["--auth-token", "s3cret"]);
    assert!(exits_within(&mut follower, 120), "the late follower failed: {}", stderr_of(&mut follower));
    assert_eq!(csv_steps(&evals.join("checkpoints.csv")), [2000, 4000, 6000, 8000]);

    // Its evaluations were reported back: the status shows the newest.
    let out = run(&["status", "--learner", &url, "--json", "--auth-token", "s3cret"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).expect("status JSON");
    let e = &s["latest_evaluation"];
    assert_eq!((e["step"].as_u64(), e["suite"].as_str(), e["episodes"].as_u64()), (Some(8000), Some("ep"), Some(2)));
    let last_row = std::fs::read_to_string(evals.join("checkpoints.csv")).expect("csv");
    let mae: f64 = last_row.lines().last().expect("row").split(',').nth(2).expect("mae").parse().expect("number");
    assert_eq!(e["mae_rad_s"].as_f64(), Some(mae), "the reported MAE is the row's");
    let text = run(&["status", "--learner", &url, "--auth-token", "s3cret"]);
    assert!(crate::stdout(&text).contains("evaluated step 8000: MAE"), "{}", crate::stdout(&text));
    // Reports of unknown steps or non-finite values are refused and change
    // nothing.
    rt.block_on(async {
        let mut c = client(&url).await;
        for (step, mae) in [(123, 0.5), (8000, f64::NAN), (8000, -1.0)] {
            let bad =
                v1::Evaluation { step, mae_rad_s: mae, suite: "ep".into(), episodes: 2, ..v1::Evaluation::default() };
            let mut request = tonic::Request::new(bad);
            request.metadata_mut().insert("authorization", bearer("s3cret"));
            let refused = c.report_evaluation(request).await.expect_err("refused");
            assert_eq!(refused.code(), tonic::Code::InvalidArgument, "{refused:?}");
        }
    });
    let again = run(&["status", "--learner", &url, "--json", "--auth-token", "s3cret"]);
    let s2: serde_json::Value = serde_json::from_slice(&again.stdout).expect("status JSON");
    assert_eq!(s2["latest_evaluation"], s["latest_evaluation"]);
    let _ = learner.0.kill();
}

#[test]
fn train_with_eval_follow_evaluates_every_checkpoint_beside_the_run() {
    let dir = scratch("follow-train");
    let config = dir.join("small.toml");
    std::fs::write(&config, crate::grpc::SMALL).expect("write config");
    let evals = dir.join("evals/beside");
    let out = eeac()
        .args(["train", "--transport", "grpc", "--steps", "6000", "--eval-follow", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.join("run"))
        .arg("--eval-out")
        .arg(&evals)
        .env("EEAC_PROGRESS_INTERVAL_S", "0.5")
        .output()
        .expect("train runs");
    assert!(out.status.success(), "{}", stderr(&out));
    let log = stderr(&out);
    assert!(log.contains("eval: evaluated step 6000"), "the evaluator's lines show: {log}");
    assert_eq!(csv_steps(&evals.join("checkpoints.csv")), [2000, 4000, 6000]);
    // `--eval-follow` has no learner to follow in one process.
    let inproc = run(&["train", "--transport", "inproc", "--eval-follow", "--steps", "1000"]);
    assert!(!inproc.status.success() && stderr(&inproc).contains("--transport shm or grpc"), "{}", stderr(&inproc));
}
