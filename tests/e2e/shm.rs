//! The shared-memory data plane with real processes: shm actors train,
//! mix with gRPC actors, refuse the wrong host, and survive `kill -9` on
//! either side. (Sync-mode determinism over shm is in
//! `grpc::sync_runs_are_bit_identical_over_grpc_shm_and_inproc`.)

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use eeac_proto::v1;
use iceoryx2::prelude::*;

use crate::grpc::{Proc, SMALL, client, exits_within, interrupt, start_actor_over, start_learner, status, wait_for};
use crate::{eeac, scratch};

fn actor_rows(s: &serde_json::Value) -> Vec<(u64, String, bool, u64)> {
    s["actors"]
        .as_array()
        .expect("actors")
        .iter()
        .map(|a| {
            (
                a["id"].as_u64().expect("id"),
                a["transport"].as_str().expect("transport").to_owned(),
                a["connected"].as_bool().expect("connected"),
                a["steps"].as_u64().expect("steps"),
            )
        })
        .collect()
}

type NodeId = iceoryx2::identifiers::UniqueNodeId;

/// Every iceoryx2 node on this host, with the process that made it (when
/// its details are readable).
fn all_nodes() -> Vec<(NodeId, Option<u32>)> {
    let mut nodes = Vec::new();
    Node::<iceoryx2::service::ipc_threadsafe::Service>::list(Config::global_config(), |state| {
        let pid = match &state {
            NodeState::Alive(v) => iceoryx2::node::NodeView::details(v).as_ref().map(|d| d.process_id().value() as u32),
            NodeState::Dead(v) => iceoryx2::node::NodeView::details(v).as_ref().map(|d| d.process_id().value() as u32),
            _ => None,
        };
        nodes.push((*state.node_id(), pid));
        CallbackProgression::Continue
    })
    .expect("node list");
    nodes
}

/// The nodes of process `pid` (it has at least one).
fn nodes_of(pid: u32) -> Vec<NodeId> {
    let ids: Vec<NodeId> = all_nodes().into_iter().filter(|(_, p)| *p == Some(pid)).map(|(id, _)| id).collect();
    assert!(!ids.is_empty(), "process {pid} has no iceoryx2 node");
    ids
}

/// Whether none of `ids` is listed any more, in any state: their
/// resources are gone.
fn all_removed(ids: &[NodeId]) -> bool {
    let now = all_nodes();
    ids.iter().all(|id| !now.iter().any(|(n, _)| n == id))
}

#[test]
fn learner_and_two_shm_actors_train_and_stop_together() {
    let dir = scratch("shm-train");
    let (mut learner, url) = start_learner(&dir, 100_000_000, &[]);
    let mut a0 = start_actor_over(&url, 0, "shm");
    let mut a1 = start_actor_over(&url, 1, "shm");
    wait_for("4000 trained steps", || status(&url)["env_steps"].as_u64().unwrap_or(0) >= 4000);
    let s = status(&url);
    assert_eq!(s["phase"], "training");
    let rows = actor_rows(&s);
    assert_eq!(rows.len(), 2, "{s}");
    for (i, (id, transport, connected, steps)) in rows.into_iter().enumerate() {
        assert_eq!((id, transport.as_str(), connected), (i as u64, "shm", true), "{s}");
        assert!(steps >= 2000, "{s}");
    }
    assert_eq!(s["rejected"].as_array().map(Vec::len), Some(0), "{s}");
    // Ctrl-C: the learner writes its final checkpoint and tells the shm
    // actors that training is over; they exit 0.
    interrupt(&learner.0);
    assert!(exits_within(&mut learner, 60), "learner failed");
    assert!(exits_within(&mut a0, 20), "actor 0 failed");
    assert!(exits_within(&mut a1, 20), "actor 1 failed");
}

#[test]
fn a_mixed_run_with_one_shm_and_one_grpc_actor_trains() {
    let dir = scratch("shm-mixed");
    let (mut learner, url) = start_learner(&dir, 6000, &[]);
    let _a0 = start_actor_over(&url, 0, "shm");
    let _a1 = start_actor_over(&url, 1, "grpc");
    wait_for("both actors", || actor_rows(&status(&url)).len() == 2);
    let rows = actor_rows(&status(&url));
    assert_eq!(rows[0].1, "shm");
    assert_eq!(rows[1].1, "grpc");
    wait_for("2000 steps from each actor", || actor_rows(&status(&url)).iter().all(|r| r.3 >= 2000));
    assert!(exits_within(&mut learner, 90), "learner failed");
    assert!(dir.join("run/checkpoints/step-000006000.safetensors").exists());
}

#[test]
fn shm_is_refused_clearly_off_the_learners_host_or_when_disabled() {
    let dir = scratch("shm-refused");
    let (_learner, url) = start_learner(&dir, 1_000_000, &["--actors", "1"]);
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
    rt.block_on(async {
        let mut c = client(&url).await;
        let hello = v1::ActorHello {
            host: "elsewhere".into(),
            transport: v1::Transport::Shm as i32,
            num_envs: 2,
            requested_id: None,
            host_key: "boot:00000000-0000-0000-0000-000000000000".into(),
        };
        let err = c.register(hello).await.expect_err("another host");
        assert_eq!(err.code(), tonic::Code::FailedPrecondition, "{err:?}");
        assert!(err.message().contains("--transport grpc"), "{}", err.message());
        let s = c.get_status(v1::StatusRequest {}).await.expect("status").into_inner();
        assert!(s.actors.is_empty(), "a refused actor is not registered");
    });

    let (_plain, plain_url) = start_learner(&scratch("shm-disabled"), 1_000_000, &["--no-shm"]);
    let mut actor = Proc(
        eeac()
            .args(["actor", "--learner", &plain_url, "--transport", "shm"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("actor starts"),
    );
    // A retry after the first refusal would come 0.2 s later and keep the
    // process alive: it must be gone well before the retries would end.
    assert!(!exits_within(&mut actor, 5), "refused, so it fails");
    let mut message = String::new();
    std::io::Read::read_to_string(&mut actor.0.stderr.take().expect("stderr"), &mut message).expect("stderr");
    assert!(message.contains("no shared-memory data plane"), "{message}");
}

#[test]
fn a_killed_shm_actor_blocks_nobody_is_cleaned_up_and_rejoins() {
    let dir = scratch("shm-kill-actor");
    let (_learner, url) = start_learner(&dir, 100_000_000, &[]);
    let _a0 = start_actor_over(&url, 0, "shm");
    let mut a1 = start_actor_over(&url, 1, "shm");
    wait_for("training with both actors", || status(&url)["env_steps"].as_u64().unwrap_or(0) >= 3000);
    // kill -9 a parameter subscriber: the learner's publisher must not
    // stall, and the node list shows the actor gone within about a second
    // (long before the 30 s quiet timeout), so sync updates stop waiting.
    let nodes = nodes_of(a1.0.id());
    a1.0.kill().expect("kill -9");
    let _ = a1.0.wait();
    let killed = Instant::now();
    wait_for("actor 1 marked disconnected", || actor_rows(&status(&url)).iter().any(|r| r.0 == 1 && !r.2));
    assert!(killed.elapsed() < Duration::from_secs(15), "noticed after {:?}", killed.elapsed());
    wait_for("the dead node's resources removed", || all_removed(&nodes));
    let steps = status(&url)["env_steps"].as_u64().expect("steps");
    wait_for("training to continue without actor 1", || {
        status(&url)["env_steps"].as_u64().unwrap_or(0) >= steps + 2000
    });
    let _a1 = start_actor_over(&url, 1, "shm");
    wait_for("actor 1 back", || actor_rows(&status(&url)).iter().any(|r| r.0 == 1 && r.2));
    let before = actor_rows(&status(&url))[1].3;
    wait_for("actor 1 contributing again", || actor_rows(&status(&url))[1].3 > before);
}

fn learner_on(port: u16, dir: &Path, extra: &[&str]) -> Proc {
    Proc(
        eeac()
            .args(["learner", "--listen", &format!("127.0.0.1:{port}"), "--quiet", "--out"])
            .arg(dir.join("run"))
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("learner starts"),
    )
}

#[test]
fn a_killed_learner_hangs_no_shm_actor_and_they_rejoin_the_resumed_run() {
    let dir = scratch("shm-kill-learner");
    let config = dir.join("small.toml");
    std::fs::write(&config, SMALL).expect("write config");
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let url = format!("http://127.0.0.1:{port}");
    let mut learner = learner_on(port, &dir, &["--steps", "100000000", "--config", config.to_str().expect("utf-8")]);
    let mut a0 = start_actor_over(&url, 0, "shm");
    let mut a1 = start_actor_over(&url, 1, "shm");
    let ckpt = dir.join("run/checkpoints/step-000002000.safetensors");
    wait_for("the first checkpoint", || ckpt.exists());
    // kill -9 the chunk subscriber: the actors must notice and wait for a
    // learner, not hang in a send.
    let nodes = nodes_of(learner.0.id());
    learner.0.kill().expect("kill -9");
    let _ = learner.0.wait();
    std::thread::sleep(Duration::from_secs(2));
    assert!(a0.0.try_wait().expect("wait").is_none() && a1.0.try_wait().expect("wait").is_none(), "actors wait");
    // The same run, resumed on the same port, with a new instance's
    // services; the actors re-register and the run finishes 4000 steps
    // later than its newest checkpoint.
    let newest = std::fs::read_dir(dir.join("run/checkpoints"))
        .expect("checkpoints")
        .filter_map(|e| e.ok()?.file_name().to_str()?.strip_prefix("step-")?.strip_suffix(".safetensors")?.parse().ok())
        .max()
        .unwrap_or(0u64);
    let end = newest + 4000;
    let mut resumed = learner_on(port, &dir, &["--resume", "--steps", &end.to_string()]);
    assert!(exits_within(&mut resumed, 120), "the resumed learner failed");
    assert!(dir.join(format!("run/checkpoints/step-{end:09}.safetensors")).exists());
    assert!(exits_within(&mut a0, 30), "actor 0 failed");
    assert!(exits_within(&mut a1, 30), "actor 1 failed");
    assert!(all_removed(&nodes), "the killed learner's resources were removed");
}
