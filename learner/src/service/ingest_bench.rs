//! The ingest benchmarks of `eeac bench` (`grpc/ingest`, `shm/ingest`): a
//! real service that only validates and queues, fed by synthetic actors,
//! so the figure is the edge's capacity and not the learner's.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use eeac_common::Config;
use eeac_common::rollout::TrajectoryChunk;
use eeac_proto::v1;

use super::{MAX_MESSAGE_BYTES, Running, ServeLimits, ServiceOptions};
use crate::driver::Inbound;
use crate::error::{LearnerError, Result};

/// Ingest capacity over gRPC: `actors` synthetic clients each stream
/// `chunks` copies of a pre-built valid chunk to a service that only
/// validates and queues (nothing trains); returns environment steps per
/// second received.
pub fn measure_ingest(config: &Config, actors: usize, chunks: usize, chunk: &TrajectoryChunk) -> Result<f64> {
    let bench = IngestBench::start(config, actors, chunk, v1::Transport::Grpc)?;
    let wire = v1::TrajectoryChunk::from(chunk);
    let IngestBench { running, runtime, clients, out, .. } = bench;
    let start = Instant::now();
    let sender = std::thread::spawn(move || {
        runtime.block_on(async move {
            let mut tasks = Vec::new();
            for (mut c, id) in clients {
                let mut m = wire.clone();
                m.actor_id = id;
                let stream = tokio_stream::iter((0..chunks).map(move |_| m.clone()));
                tasks.push(tokio::spawn(async move { c.push_trajectories(stream).await }));
            }
            for t in tasks {
                let _ = t.await;
            }
        })
    });
    let received = drain_ingest(&running, actors * chunks, &mut |_| {});
    let seconds = start.elapsed().as_secs_f64();
    let _ = sender.join();
    finish_ingest(running, &out, received, actors * chunks, chunk, seconds)
}

/// Ingest capacity over shared memory, as [`measure_ingest`] over gRPC:
/// `actors` threads, each an [`eeac_shm::ActorPlane`] registered over gRPC
/// like a real shm actor, send `chunks` chunks each (laid out anew for every
/// send, as an actor does); the service's shm thread decodes, validates and
/// queues them. Each sender keeps at most [`eeac_shm::CHUNK_BUFFER`] chunks
/// in flight, sleeping meanwhile, so nothing is overwritten and the
/// measurement is of the learner's side (a sync-mode actor sends one chunk
/// per version, far less).
pub fn measure_shm_ingest(config: &Config, actors: usize, chunks: usize, chunk: &TrajectoryChunk) -> Result<f64> {
    let words = eeac_shm::layout::payload_words(
        chunk.obs_dim,
        chunk.num_envs,
        chunk.num_steps,
        chunk.final_obs.len(),
        chunk.episodes.len(),
    )
    .ok_or_else(|| bench_error("the chunk size overflows".into()))?;
    let bench = IngestBench::start(config, actors, chunk, v1::Transport::Shm)?;
    let IngestBench { running, out, names, clients, .. } = bench;
    let ids: Vec<u32> = clients.iter().map(|(_, id)| *id).collect();
    let planes = names.ok_or_else(|| bench_error("the learner created no shm plane".into())).and_then(|names| {
        ids.iter()
            .map(|id| eeac_shm::ActorPlane::open(&names, *id, words).map_err(|e| bench_error(e.to_string())))
            .collect::<Result<Vec<_>>>()
    });
    let planes = match planes {
        Ok(p) => p,
        Err(e) => {
            running.stop("finished");
            return Err(e);
        }
    };
    // Per sender: chunks taken off the queue (and whether the measurement
    // is over), and a condition variable it sleeps on while it has
    // `CHUNK_BUFFER` chunks in flight.
    let pace: Arc<Vec<Pace>> =
        Arc::new(ids.iter().map(|_| (Mutex::new((0, false)), std::sync::Condvar::new())).collect());
    let start = Instant::now();
    let senders: Vec<_> = planes
        .into_iter()
        .enumerate()
        .map(|(slot, plane)| {
            let mut chunk = chunk.clone();
            chunk.actor_id = ids[slot];
            let pace = pace.clone();
            std::thread::spawn(move || -> std::result::Result<(), eeac_shm::ShmError> {
                let mut scratch = Vec::new();
                let (lock, woken) = &pace[slot];
                for sent in 0..chunks {
                    let mut p = lock.lock().expect("no panics while pacing");
                    while sent - p.0 >= eeac_shm::CHUNK_BUFFER && !p.1 {
                        p = woken.wait(p).expect("no panics while pacing");
                    }
                    if p.1 {
                        break;
                    }
                    drop(p);
                    plane.send(&chunk, &mut scratch)?;
                }
                Ok(())
            })
        })
        .collect();
    let received = drain_ingest(&running, actors * chunks, &mut |actor| {
        if let Some(slot) = ids.iter().position(|id| *id == actor) {
            pace[slot].0.lock().expect("no panics while pacing").0 += 1;
            pace[slot].1.notify_one();
        }
    });
    let seconds = start.elapsed().as_secs_f64();
    for (lock, woken) in pace.iter() {
        lock.lock().expect("no panics while pacing").1 = true;
        woken.notify_one();
    }
    let sent = senders.into_iter().map(|s| s.join()).collect::<Vec<_>>();
    let outcome = finish_ingest(running, &out, received, actors * chunks, chunk, seconds);
    for s in sent {
        if let Ok(Err(e)) = s {
            return Err(bench_error(e.to_string()));
        }
    }
    outcome
}

/// One benchmark sender's pacing: (chunks consumed, measurement over) and
/// the condition variable it sleeps on.
type Pace = (Mutex<(usize, bool)>, std::sync::Condvar);

fn bench_error(reason: String) -> LearnerError {
    LearnerError::BadChunk { actor: 0, reason }
}

/// A service with `actors` registered synthetic actors, for the ingest
/// benchmarks.
struct IngestBench {
    running: Running,
    runtime: tokio::runtime::Runtime,
    clients: Vec<(v1::learner_client::LearnerClient<tonic::transport::Channel>, u32)>,
    names: Option<eeac_shm::ServiceNames>,
    out: PathBuf,
}

impl IngestBench {
    fn start(config: &Config, actors: usize, chunk: &TrajectoryChunk, transport: v1::Transport) -> Result<IngestBench> {
        let out = std::env::temp_dir().join(format!("eeac-ingest-{}", std::process::id()));
        let options = ServiceOptions {
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            out: out.clone(),
            run_id: "ingest".into(),
            auth_token: None,
            shm: transport == v1::Transport::Shm,
            health_listen: None,
            tls: None,
            metrics_listen: None,
            linger: Duration::ZERO,
            follower_wait: Duration::ZERO,
            limits: ServeLimits::default(),
        };
        let mut config = config.clone();
        config.run.actors = actors;
        let running = Running::start(&config, (0, 0, 0), &options)?;
        let url = format!("http://{}", running.addr);
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(LearnerError::io("cannot start a runtime for", &out))?;
        let (clients, names) = runtime.block_on(async {
            let mut ids = Vec::new();
            let mut names = None;
            for _ in 0..actors {
                let mut c = v1::learner_client::LearnerClient::connect(url.clone())
                    .await
                    .map_err(|e| bench_error(e.to_string()))?
                    .max_encoding_message_size(MAX_MESSAGE_BYTES);
                let hello = v1::ActorHello {
                    host: "bench".into(),
                    transport: transport as i32,
                    num_envs: chunk.num_envs as u32,
                    requested_id: None,
                    host_key: eeac_shm::host_key().unwrap_or_default(),
                };
                let a = c.register(hello).await.map_err(|e| bench_error(e.to_string()))?.into_inner();
                names =
                    a.shm.map(|s| eeac_shm::ServiceNames { trajectories: s.trajectories, parameters: s.parameters });
                ids.push((c, a.actor_id));
            }
            Ok::<_, LearnerError>((ids, names))
        })?;
        Ok(IngestBench { running, runtime, clients, names, out })
    }
}

/// Takes `total` chunks off the service's queue (calling `took` with each
/// sender); returns the environment steps received.
fn drain_ingest(running: &Running, total: usize, took: &mut dyn FnMut(u32)) -> u64 {
    let mut received = 0u64;
    for _ in 0..total {
        match running.inbound.recv_timeout(Duration::from_secs(30)) {
            Ok(Inbound::Chunk(c)) => {
                received += c.steps() as u64;
                took(c.actor_id);
            }
            Ok(Inbound::Failed { .. }) | Err(_) => break,
        }
    }
    received
}

fn finish_ingest(
    running: Running,
    out: &std::path::Path,
    received: u64,
    total: usize,
    chunk: &TrajectoryChunk,
    seconds: f64,
) -> Result<f64> {
    running.stop("finished");
    let _ = std::fs::remove_dir_all(out);
    let want = total as u64 * chunk.steps() as u64;
    if received != want {
        return Err(bench_error(format!("received {received} of {want} steps")));
    }
    Ok(received as f64 / seconds)
}
