//! Real iceoryx2 services inside one test process (the cross-process
//! behaviour, `kill -9` included, is tested end to end with the `eeac`
//! binary).

use std::sync::Arc;
use std::time::{Duration, Instant};

use eeac_common::nn::POLICY_NUM_PARAMS;
use eeac_common::obs_norm::ObsNormalizer;

use super::*;

fn snapshot(version: u64) -> PolicySnapshot {
    PolicySnapshot {
        version,
        policy_params: (0..POLICY_NUM_PARAMS).map(|k| (k as f32 + version as f32) * 1e-3).collect(),
        obs_norm: ObsNormalizer::new(true, eeac_common::observation::BASE_OBS_DIM),
    }
}

fn receive_all(plane: &LearnerPlane, want: usize) -> Vec<(u32, std::result::Result<TrajectoryChunk, WireError>)> {
    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while got.len() < want && Instant::now() < deadline {
        let r = plane
            .receive(Duration::from_millis(200), &mut |h, w| got.push((h.actor_id, layout::decode(h, w))))
            .expect("receive");
        assert_eq!(r.lost, 0, "nothing overwritten");
    }
    got
}

fn words(chunk: &TrajectoryChunk) -> usize {
    let mut w = Vec::new();
    layout::encode(chunk, &mut w);
    w.len()
}

#[test]
fn chunks_from_two_actors_reach_the_learner_intact() {
    let learner = LearnerPlane::create("test-two-actors").expect("learner plane");
    let base = layout::tests::chunk();
    let actors: Vec<ActorPlane> =
        (0..2).map(|id| ActorPlane::open(learner.names(), id, words(&base)).expect("actor plane")).collect();
    let mut scratch = Vec::new();
    for (id, a) in actors.iter().enumerate() {
        for v in 0..3 {
            let chunk = TrajectoryChunk { actor_id: id as u32, policy_version: v, ..base.clone() };
            a.send(&chunk, &mut scratch).expect("send");
        }
    }
    let got = receive_all(&learner, 6);
    assert_eq!(got.len(), 6);
    let mut seen: Vec<(u32, u64)> = got
        .into_iter()
        .map(|(id, c)| {
            let c = c.expect("valid chunk");
            assert_eq!(c.actor_id, id);
            assert!(
                TrajectoryChunk { actor_id: base.actor_id, policy_version: base.policy_version, ..c.clone() } == base
            );
            (id, c.policy_version)
        })
        .collect();
    seen.sort_unstable();
    assert_eq!(seen, vec![(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]);
    let peers = learner.tend().expect("tend");
    assert_eq!(peers, Peers { alive: vec![0, 1], dead: vec![], complete: true });
    drop(actors);
    assert_eq!(learner.tend().expect("tend").alive, Vec::<u32>::new(), "closed actors leave the service");
}

#[test]
fn a_chunk_larger_than_the_first_one_still_goes_through() {
    let learner = LearnerPlane::create("test-grow").expect("learner plane");
    let small = layout::tests::chunk();
    let actor = ActorPlane::open(learner.names(), 0, 16).expect("actor plane");
    let mut scratch = Vec::new();
    actor.send(&small, &mut scratch).expect("send beyond the initial size");
    let got = receive_all(&learner, 1);
    assert!(got[0].1.as_ref().expect("valid") == &small);
}

#[test]
fn a_corrupt_chunk_is_reported_with_its_sender_and_the_next_one_still_arrives() {
    let learner = LearnerPlane::create("test-corrupt").expect("learner plane");
    let base = layout::tests::chunk();
    let actor = ActorPlane::open(learner.names(), 3, words(&base)).expect("actor plane");
    let mut nan = base.clone();
    nan.actor_id = 3;
    nan.rewards[2] = f32::NAN;
    let mut scratch = Vec::new();
    actor.send(&nan, &mut scratch).expect("send");
    actor.send(&TrajectoryChunk { actor_id: 3, ..base.clone() }, &mut scratch).expect("send");
    let got = receive_all(&learner, 2);
    assert_eq!(got[0].0, 3);
    assert_eq!(got[0].1.as_ref().expect_err("NaN reward").kind, "non_finite");
    assert!(got[1].1.is_ok());
}

#[test]
fn parameters_reach_every_actor_and_a_late_joiner_gets_only_the_latest() {
    let learner = LearnerPlane::create("test-params").expect("learner plane");
    let early = ActorPlane::open(learner.names(), 0, 64).expect("actor plane");
    for v in 1..=3 {
        learner.publish(&snapshot(v), false).expect("publish");
    }
    let late = ActorPlane::open(learner.names(), 1, 64).expect("actor plane");
    learner.tend().expect("tend");
    for (who, actor) in [("early", &early), ("late", &late)] {
        let got = actor.next_params(Duration::from_secs(5)).expect("receive");
        assert!(
            got == Some(Params::Version(snapshot(3))),
            "{who}: latest wins, got {:?}",
            got.map(|p| match p {
                Params::Version(s) => s.version,
                Params::Finished => u64::MAX,
            })
        );
        assert_eq!(actor.next_params(Duration::from_millis(20)).expect("receive"), None, "{who}: nothing newer");
    }
    learner.publish(&snapshot(4), true).expect("publish");
    assert_eq!(early.next_params(Duration::from_secs(5)).expect("receive"), Some(Params::Finished));
    assert_eq!(early.learner_alive(), Liveness::Alive);
    let probe = ActorPlane::open(learner.names(), 2, 64).expect("actor plane");
    let _ = probe.next_params(Duration::from_secs(1)).expect("receive the history");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(probe.next_params(Duration::ZERO).expect("receive"));
    });
    let got = rx.recv_timeout(Duration::from_secs(5)).expect("a zero timeout takes what is there and returns");
    assert_eq!(got, None);
    drop(learner);
    assert_eq!(early.learner_alive(), Liveness::Gone, "a closed learner is gone");
}

#[test]
fn chunks_overwritten_in_a_full_buffer_are_counted_as_lost() {
    let learner = LearnerPlane::create("test-overflow").expect("learner plane");
    let base = layout::tests::chunk();
    let actor = ActorPlane::open(learner.names(), 0, words(&base)).expect("actor plane");
    let mut scratch = Vec::new();
    let sent = CHUNK_BUFFER + 2;
    for v in 0..sent as u64 {
        actor.send(&TrajectoryChunk { policy_version: v, ..base.clone() }, &mut scratch).expect("never blocks");
    }
    let mut versions = Vec::new();
    let r = learner
        .receive(Duration::from_secs(5), &mut |h, w| versions.push(layout::decode(h, w).expect("valid").policy_version))
        .expect("receive");
    assert_eq!(r, Received { chunks: CHUNK_BUFFER, lost: 2 });
    assert_eq!(versions, (2..sent as u64).collect::<Vec<_>>(), "the oldest were overwritten");
    // The next one follows on without a gap.
    actor.send(&base, &mut scratch).expect("send");
    let r = learner.receive(Duration::from_secs(5), &mut |_, _| {}).expect("receive");
    assert_eq!(r, Received { chunks: 1, lost: 0 });
}

#[test]
fn a_waiting_actor_wakes_when_parameters_arrive() {
    let learner = Arc::new(LearnerPlane::create("test-wake").expect("learner plane"));
    let actor = ActorPlane::open(learner.names(), 0, 64).expect("actor plane");
    let publisher = {
        let learner = learner.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            learner.publish(&snapshot(7), false).expect("publish");
        })
    };
    let start = Instant::now();
    let got = actor.next_params(Duration::from_secs(10)).expect("receive");
    assert!(got == Some(Params::Version(snapshot(7))));
    assert!(start.elapsed() < Duration::from_secs(5), "woken by the event, not by the timeout");
    publisher.join().expect("publisher thread");
}

#[test]
fn two_runs_never_see_each_others_data_and_a_missing_service_is_a_clear_error() {
    let a = LearnerPlane::create("same-run").expect("learner plane");
    let b = LearnerPlane::create("same-run").expect("a second instance of the same run");
    assert_ne!(a.names(), b.names());
    let actor = ActorPlane::open(a.names(), 0, 64).expect("actor plane");
    b.publish(&snapshot(9), false).expect("publish");
    assert_eq!(actor.next_params(Duration::from_millis(50)).expect("receive"), None);

    let gone = ServiceNames::new("no-such-run", "0000000000000000");
    let err = ActorPlane::open(&gone, 0, 64).expect_err("no learner");
    assert!(matches!(err, ShmError::Missing { .. }), "{err}");
    assert!(err.to_string().contains("--transport grpc"), "{err}");
}

#[test]
fn names_are_sanitised_and_hosts_have_a_key() {
    let n = ServiceNames::new("runs/a b:c", "00ff");
    assert_eq!(n.trajectories, "eeac/runs_a_b_c/00ff/trajectories");
    assert_eq!(n.parameters, "eeac/runs_a_b_c/00ff/parameters");
    let long = ServiceNames::new(&"x".repeat(500), "1");
    assert!(long.trajectories.len() < ServiceName::max_len());
    assert_eq!(host_key(), host_key());
    assert!(host_key().is_some(), "Linux has a boot id");
    assert_ne!(new_instance(), new_instance());
}
