//! The distributed service with real processes on loopback: a learner, actor
//! processes, status, checkpoints, bad input, reproducibility.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use eeac_common::checkpoint::Checkpoint;
use eeac_proto::v1;
use eeac_proto::v1::learner_client::LearnerClient;

use crate::{eeac, run, scratch, stderr, stdout};

/// 1000 steps per update with two actors of two envs (250-step episodes).
pub const SMALL: &str = "[ppo]\nnum_steps = 250\nreward_scale = 0.1\n[task]\nep_episode_s = 0.25\n\
[run]\nactors = 2\nenvs_per_actor = 2\ncheckpoint_every_steps = 2000\nstraggler_deadline_s = 20.0\n";

/// A process; killed on drop if still running.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn interrupt(child: &Child) {
    signal(child.id(), "INT");
}

/// Sends `SIG<name>` (`INT`, `TERM`, `STOP`, `CONT`, `9`, ...) to process
/// `pid` with kill(1), and checks that kill succeeded.
pub fn signal(pid: u32, name: &str) {
    kill(name, &pid.to_string());
}

/// Sends `SIG<name>` to every process of the process group `pgid`.
pub fn signal_group(pgid: u32, name: &str) {
    kill(name, &format!("-{pgid}"));
}

/// Runs `kill -s <name> -- <target>`. The signal goes in `-s` and the
/// target after `--` because kill(1) of procps-ng 4.0 misreads the short
/// form `kill -9 -<pgid>`: it takes `-<first digit>` of the group for the
/// target, so `kill -9 -12345` is `kill(-1, SIGKILL)`, every process the
/// caller may signal.
fn kill(name: &str, target: &str) {
    let ok = std::process::Command::new("kill").args(["-s", name, "--", target]).status().expect("kill runs");
    assert!(ok.success(), "kill -s {name} -- {target} failed");
}

/// Starts `eeac learner` on a free port; returns it and its URL.
pub fn start_learner(dir: &Path, steps: u64, extra: &[&str]) -> (Proc, String) {
    let config = dir.join("small.toml");
    std::fs::write(&config, SMALL).expect("write config");
    let config = config.to_str().expect("utf-8");
    let steps = steps.to_string();
    let args = [&["--steps", &steps, "--config", config][..], extra].concat();
    spawn_learner("127.0.0.1:0", dir, &args)
}

/// Starts `eeac learner --listen <listen> --out <dir>/run` with `args`;
/// returns it and its URL, read from its first line.
pub fn spawn_learner(listen: &str, dir: &Path, args: &[&str]) -> (Proc, String) {
    spawn_learner_with_env(listen, dir, args, &[])
}

/// [`spawn_learner`] with environment variables `env` set for the learner.
pub fn spawn_learner_with_env(listen: &str, dir: &Path, args: &[&str], env: &[(&str, &str)]) -> (Proc, String) {
    let mut child = eeac()
        .args(["learner", "--listen", listen, "--quiet", "--out"])
        .arg(dir.join("run"))
        .args(args)
        .envs(env.iter().copied())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("learner starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line).expect("address line");
    let addr = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("unexpected first line {line:?}"));
    let url = format!("http://{addr}");
    (Proc(child), url)
}

fn start_actor(url: &str, id: u32) -> Proc {
    start_actor_over(url, id, "grpc")
}

/// Starts `eeac actor` with data plane `transport`.
pub fn start_actor_over(url: &str, id: u32, transport: &str) -> Proc {
    spawn_actor(url, id, transport, Stdio::piped())
}

/// [`start_actor_over`], with the actor's standard error written to `log`
/// (for tests that show it when they fail).
pub fn start_actor_logged(url: &str, id: u32, transport: &str, log: &Path) -> Proc {
    spawn_actor(url, id, transport, std::fs::File::create(log).expect("create the actor's log").into())
}

fn spawn_actor(url: &str, id: u32, transport: &str, stderr: Stdio) -> Proc {
    Proc(
        eeac()
            .args(["actor", "--learner", url, "--transport", transport, "--id", &id.to_string()])
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .expect("actor starts"),
    )
}

pub fn status(url: &str) -> serde_json::Value {
    let out = run(&["status", "--learner", url, "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    serde_json::from_str(stdout(&out).trim()).expect("status JSON")
}

/// Waits for `child` to exit and returns whether it succeeded; fails the
/// test with the child's standard error if it is still running after
/// `seconds`.
pub fn exits_within(child: &mut Proc, seconds: u64) -> bool {
    let deadline = Instant::now() + Duration::from_secs(seconds);
    loop {
        if let Some(s) = child.0.try_wait().expect("wait") {
            return s.success();
        }
        if Instant::now() >= deadline {
            let _ = child.0.kill();
            let _ = child.0.wait();
            let mut err = String::new();
            if let Some(mut e) = child.0.stderr.take() {
                let _ = std::io::Read::read_to_string(&mut e, &mut err);
            }
            panic!("process {} did not exit within {seconds} s; its stderr:\n{err}", child.0.id());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub fn wait_for(what: &str, mut ok: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(90);
    while !ok() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn learner_and_two_actors_train_report_status_and_serve_checkpoints() {
    let dir = scratch("grpc-train");
    let (mut learner, url) = start_learner(&dir, 100_000_000, &[]);
    let before = status(&url);
    assert_eq!(before["phase"], "waiting_for_actors");
    let _a0 = start_actor(&url, 0);
    let _a1 = start_actor(&url, 1);
    wait_for("4000 trained steps", || status(&url)["env_steps"].as_u64().unwrap_or(0) >= 4000);
    let s = status(&url);
    assert_eq!(s["phase"], "training");
    assert_eq!(s["mode"], "sync");
    let actors = s["actors"].as_array().expect("actors");
    assert_eq!(actors.len(), 2, "{s}");
    for (i, a) in actors.iter().enumerate() {
        assert_eq!(a["id"], i as u64);
        assert_eq!(a["connected"], true);
        assert_eq!(a["transport"], "grpc");
        assert!(a["steps"].as_u64().expect("steps") >= 2000, "{a}");
    }
    let version = s["policy_version"].as_u64().expect("version");
    assert!(version >= 4 && s["updates"].as_u64() >= Some(4), "{s}");
    assert!(s["latest_checkpoint_step"].as_u64() >= Some(2000), "{s}");
    assert_eq!(s["rejected"].as_array().map(Vec::len), Some(0));

    // Checkpoints: listed, pulled intact (the same bytes as on disk).
    let out = run(&["checkpoints", "list", "--learner", &url, "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let list: serde_json::Value = serde_json::from_str(&stdout(&out)).expect("json");
    let first = &list.as_array().expect("array")[0];
    assert_eq!(first["step"], 2000);
    assert_eq!(first["policy_version"], 2, "one version per 1000-step update");
    assert!(first["written_unix_s"].as_f64().is_some_and(|t| t > 1.0e9), "{first}");
    let pulled = dir.join("pulled.safetensors");
    let out = run(&["checkpoints", "pull", "--learner", &url, "--step", "2000", "-o", pulled.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    let on_disk = std::fs::read(dir.join("run/checkpoints/step-000002000.safetensors")).expect("on disk");
    assert_eq!(std::fs::read(&pulled).expect("pulled"), on_disk);
    Checkpoint::from_bytes(&on_disk).expect("verifies");
    let out = run(&["checkpoints", "pull", "--learner", &url, "--step", "123", "-o", "/tmp/never.safetensors"]);
    assert!(!out.status.success() && stderr(&out).contains("no checkpoint at step 123"), "{}", stderr(&out));

    // Ctrl-C: the learner finishes its update, writes a final checkpoint and
    // exits 0; the actors see the end of the parameter stream and exit too.
    interrupt(&learner.0);
    let status = learner.0.wait().expect("learner exits");
    assert!(status.success(), "learner exited with {status}");
    let rows = std::fs::read_to_string(dir.join("run/progress.csv")).expect("progress");
    let last_step = rows.lines().last().expect("rows").split(',').next().expect("step").to_owned();
    assert!(dir.join(format!("run/checkpoints/step-{last_step:0>9}.safetensors")).exists(), "final checkpoint");
}

#[test]
fn sync_runs_are_bit_identical_over_grpc_shm_and_inproc() {
    let dir = scratch("grpc-repro");
    let config = dir.join("small.toml");
    std::fs::write(&config, SMALL).expect("write config");
    let mut tensors = Vec::new();
    for (name, transport) in [("g1", "grpc"), ("g2", "grpc"), ("i1", "inproc"), ("s1", "shm")] {
        let out = run(&[
            "train",
            "--quiet",
            "--transport",
            transport,
            "--steps",
            "4000",
            "--config",
            config.to_str().expect("utf-8"),
            "--out",
            dir.join(name).to_str().expect("utf-8"),
        ]);
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        let bytes = std::fs::read(dir.join(name).join("checkpoints/step-000004000.safetensors")).expect("checkpoint");
        tensors.push(Checkpoint::from_bytes(&bytes).expect("verifies").tensors);
    }
    assert_eq!(tensors[0], tensors[1], "two grpc runs differ");
    assert_eq!(tensors[0], tensors[2], "grpc differs from inproc");
    assert_eq!(tensors[0], tensors[3], "shm differs from grpc and inproc");
}

pub async fn client(url: &str) -> LearnerClient<tonic::transport::Channel> {
    LearnerClient::connect(url.to_owned()).await.expect("connects").max_encoding_message_size(80 << 20)
}

fn chunk_for(actor: u32, envs: usize, version: u64) -> v1::TrajectoryChunk {
    let steps = 250;
    let n = envs * steps;
    let mut stats = eeac_common::obs_norm::ObsStats::new(7);
    for _ in 0..n {
        stats.push(&[0.0; 7]);
    }
    let c = eeac_common::rollout::TrajectoryChunk {
        actor_id: actor,
        policy_version: version,
        num_envs: envs,
        num_steps: steps,
        obs_dim: 7,
        obs: vec![0.1; n * 7],
        actions: vec![0.5; n * 4],
        logprobs: vec![1.0; n],
        rewards: vec![-0.1; n],
        terminated: vec![false; n],
        truncated: vec![false; n],
        next_obs: vec![0.0; envs * 7],
        final_obs: Vec::new(),
        obs_stats: stats,
        episodes: Vec::new(),
        state_dim: 0,
        initial_states: Vec::new(),
    };
    v1::TrajectoryChunk::from(&c)
}

#[test]
fn bad_input_is_refused_counted_and_changes_nothing() {
    let dir = scratch("grpc-bad");
    let (_learner, url) = start_learner(&dir, 1_000_000, &["--actors", "1"]);
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
    rt.block_on(async {
        let mut c = client(&url).await;
        let hello = v1::ActorHello {
            host: "test".into(),
            transport: v1::Transport::Grpc as i32,
            num_envs: 2,
            requested_id: None,
            host_key: String::new(),
        };
        let id = c.register(hello).await.expect("registers").into_inner().actor_id;
        let pusher = c.clone();
        let push = |m: v1::TrajectoryChunk| {
            let mut c = pusher.clone();
            async move { c.push_trajectories(tokio_stream::iter(vec![m])).await }
        };
        let mut cases: Vec<(&str, v1::TrajectoryChunk)> = Vec::new();
        let mut short = chunk_for(id, 2, 0);
        short.obs.as_mut().expect("obs").data.truncate(100);
        cases.push(("bad_shape", short));
        let mut nan = chunk_for(id, 2, 0);
        nan.rewards = Some(eeac_proto::convert::tensor(&[f32::NAN; 500], &[500]));
        cases.push(("non_finite", nan));
        cases.push(("unknown_actor", chunk_for(77, 2, 0)));
        cases.push(("future_version", chunk_for(id, 2, 5)));
        cases.push(("bad_shape", chunk_for(id, 3, 0)));
        // Over the 64 MiB message limit.
        let mut big = chunk_for(id, 2, 0);
        big.obs.as_mut().expect("obs").data = vec![0u8; 70 << 20];
        cases.push(("oversized", big));
        for (kind, m) in cases {
            let err = push(m).await.expect_err("refused");
            assert!(
                matches!(
                    err.code(),
                    tonic::Code::InvalidArgument | tonic::Code::OutOfRange | tonic::Code::ResourceExhausted
                ),
                "{kind}: {err:?}"
            );
            if kind != "oversized" {
                assert_eq!(err.code(), tonic::Code::InvalidArgument, "{kind}: {err:?}");
            }
        }
        let s = c.get_status(v1::StatusRequest {}).await.expect("status").into_inner();
        let count = |k: &str| s.rejected.iter().find(|r| r.reason == k).map_or(0, |r| r.count);
        assert_eq!(count("bad_shape"), 2, "{:?}", s.rejected);
        assert_eq!(count("non_finite"), 1);
        assert_eq!(count("unknown_actor"), 1);
        assert_eq!(count("future_version"), 1);
        assert_eq!(count("oversized"), 1, "{:?}", s.rejected);
        assert_eq!((s.env_steps, s.updates, s.policy_version), (0, 0, 0), "nothing changed");
        // A valid chunk still goes through.
        push(chunk_for(id, 2, 0)).await.expect("a valid chunk is accepted");
    });
}

#[test]
fn auth_token_is_required_when_set() {
    let dir = scratch("grpc-auth");
    let (_learner, url) = start_learner(&dir, 1_000_000, &["--auth-token", "s3cret"]);
    let out = run(&["status", "--learner", &url]);
    assert!(!out.status.success());
    assert!(stderr(&out).to_lowercase().contains("auth"), "{}", stderr(&out));
    let out = run(&["status", "--learner", &url, "--auth-token", "s3cret", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn an_actor_started_before_the_learner_connects_when_it_comes() {
    let dir = scratch("grpc-late");
    // A free port, released for the learner to take.
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let url = format!("http://127.0.0.1:{port}");
    let _actor = start_actor(&url, 0);
    std::thread::sleep(Duration::from_millis(700));
    let config = dir.join("small.toml");
    std::fs::write(&config, SMALL).expect("write config");
    let mut learner = Proc(
        eeac()
            .args(["learner", "--listen", &format!("127.0.0.1:{port}"), "--quiet", "--steps", "3000", "--actors", "1"])
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(dir.join("run"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("learner starts"),
    );
    // It finishes only if the actor reconnected.
    assert!(exits_within(&mut learner, 60), "the late learner failed");
    assert!(dir.join("run/checkpoints/step-000003000.safetensors").exists());
}

#[test]
fn a_killed_actor_is_dropped_and_a_restarted_one_rejoins() {
    let dir = scratch("grpc-kill");
    let (_learner, url) = start_learner(&dir, 100_000_000, &[]);
    let _a0 = start_actor(&url, 0);
    let mut a1 = start_actor(&url, 1);
    wait_for("training with both actors", || status(&url)["env_steps"].as_u64().unwrap_or(0) >= 3000);
    // SIGKILL: no goodbye. The learner notices the closed stream and stops
    // waiting for it; training goes on with actor 0.
    a1.0.kill().expect("kill -9");
    let _ = a1.0.wait();
    wait_for("actor 1 marked disconnected", || {
        status(&url)["actors"].as_array().is_some_and(|a| a.iter().any(|x| x["id"] == 1 && x["connected"] == false))
    });
    let steps = status(&url)["env_steps"].as_u64().expect("steps");
    wait_for("training to continue without actor 1", || {
        status(&url)["env_steps"].as_u64().unwrap_or(0) >= steps + 2000
    });
    // A restarted actor takes its id back and contributes again.
    let _a1 = start_actor(&url, 1);
    wait_for("actor 1 back", || {
        status(&url)["actors"].as_array().is_some_and(|a| a.iter().any(|x| x["id"] == 1 && x["connected"] == true))
    });
    let before = status(&url)["actors"][1]["steps"].as_u64().expect("steps");
    wait_for("actor 1 contributing again", || status(&url)["actors"][1]["steps"].as_u64().unwrap_or(0) > before);
}

#[test]
fn a_resumed_run_whose_actor_died_starts_elastically_and_finishes_with_one() {
    let dir = scratch("grpc-elastic");
    let config = dir.join("elastic.toml");
    std::fs::write(&config, format!("{SMALL}start_deadline_s = 2.0\n")).expect("write config");
    // One port for both learners: the surviving actor reconnects to it.
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let listen = format!("127.0.0.1:{port}");
    let spawn_learner = |args: &[&str]| spawn_learner(&listen, &dir, args);
    let config_arg = config.to_str().expect("utf-8");
    let (mut learner, url) = spawn_learner(&["--steps", "100000000", "--config", config_arg]);
    let a0 = start_actor(&url, 0);
    let mut a1 = start_actor(&url, 1);
    wait_for("a checkpoint", || status(&url)["latest_checkpoint_step"].as_u64().unwrap_or(0) >= 2000);
    let s = status(&url);
    assert_eq!((s["planned_actors"].as_u64(), s["started_with_actors"].as_u64()), (Some(2), Some(2)), "{s}");
    // The learner and one actor die; nobody restarts the actor.
    learner.0.kill().expect("kill -9 the learner");
    let _ = learner.0.wait();
    a1.0.kill().expect("kill -9 actor 1");
    let _ = a1.0.wait();
    drop(a1);
    let newest = std::fs::read_dir(dir.join("run/checkpoints"))
        .expect("checkpoints")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .max()
        .expect("a checkpoint file");
    let resumed_from = Checkpoint::from_bytes(&std::fs::read(&newest).expect("read checkpoint"))
        .expect("a valid checkpoint")
        .meta
        .step;
    // Resumed, it would wait for 2 actors forever; it starts with actor 0
    // (which reconnects by itself) after the 2 s deadline.
    let target = resumed_from + 20_000;
    let (mut learner, url) = spawn_learner(&["--resume", "--steps", &target.to_string()]);
    let started = Instant::now();
    let mut seen = None;
    while seen.is_none() && started.elapsed() < Duration::from_secs(60) {
        let out = run(&["status", "--learner", &url, "--json"]);
        if !out.status.success() {
            break; // finished already
        }
        let s: serde_json::Value = serde_json::from_str(stdout(&out).trim()).expect("status JSON");
        if s["phase"] == "training" {
            seen = Some(s);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let s = seen.expect("the resumed learner trained");
    assert_eq!((s["planned_actors"].as_u64(), s["started_with_actors"].as_u64()), (Some(2), Some(1)), "{s}");
    assert!(started.elapsed() >= Duration::from_secs(2), "it did not wait for the deadline");
    let text = stdout(&run(&["status", "--learner", &url]));
    assert!(text.contains("elastic start: began with 1 of 2"), "{text}");
    assert!(exits_within(&mut learner, 120), "the resumed run did not finish");
    let mut err = String::new();
    std::io::Read::read_to_string(&mut learner.0.stderr.take().expect("stderr"), &mut err).expect("stderr");
    assert!(err.contains("starting with 1 of 2 actors"), "{err}");
    let last = dir.join(format!("run/checkpoints/step-{target:09}.safetensors"));
    assert!(last.exists(), "no final checkpoint at step {target}");
    drop(a0);
}

#[test]
fn a_lingering_finished_learner_still_serves_its_final_checkpoint() {
    let dir = scratch("grpc-linger");
    let (mut learner, url) = start_learner(&dir, 4000, &["--linger-s", "60"]);
    let _a0 = start_actor(&url, 0);
    let _a1 = start_actor(&url, 1);
    wait_for("the run to finish", || status(&url)["phase"] == "finished");
    // Training is over, the process is still there and answers.
    assert!(learner.0.try_wait().expect("wait").is_none(), "the learner did not linger");
    let pulled = dir.join("final.safetensors");
    let out =
        run(&["checkpoints", "pull", "--learner", &url, "--step", "latest", "-o", pulled.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).starts_with("step 4000:"), "{}", stderr(&out));
    let served = std::fs::read(&pulled).expect("pulled file");
    let on_disk = std::fs::read(dir.join("run/checkpoints/step-000004000.safetensors")).expect("final checkpoint");
    assert_eq!(served, on_disk);
    // An interrupt ends the linger at once.
    interrupt(&learner.0);
    assert!(exits_within(&mut learner, 20), "the lingering learner did not stop cleanly");
}
