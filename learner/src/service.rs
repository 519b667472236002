//! The learner as a gRPC service (`eeac learner`): actors register, stream
//! chunks and follow parameter versions; users query status and download
//! checkpoints. The control plane is this service; the data plane is
//! `PushTrajectories`/`WatchParameters` for `grpc` actors.
//!
//! Threads: tonic serves on a small tokio runtime; the training loop
//! ([`crate::driver`]) runs on the calling thread, and the two meet through a
//! bounded channel (chunks in) and a `watch` channel (parameters out, latest
//! value wins). Handlers are thin: validate, convert, hand off.
//!
//! Validation at the edge, before anything changes: the actor must be
//! registered, the chunk must convert (shapes, byte counts, flags), hold only
//! finite values, have the run's step count and the actor's env count, and
//! carry a policy version that is not from the future. A refused chunk ends
//! its stream with `INVALID_ARGUMENT` and is counted in the status by reason.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use eeac_common::Config;
use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_proto::v1;
use eeac_proto::v1::learner_server::{Learner as LearnerRpc, LearnerServer};
use sha2::{Digest, Sha256};
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::driver::{self, Inbound, LoopSummary, RecvError, Transport, UpdateReport};
use crate::error::{LearnerError, Result};
use crate::ppo::{Misfit, misfit};
use crate::{Learner, store};

/// Largest message the service accepts, bytes (a chunk of 64 envs × 500
/// steps is about 2.5 MB); clients use the same limit.
pub const MAX_MESSAGE_BYTES: usize = eeac_proto::client::MAX_MESSAGE_BYTES;
/// An actor not heard from for this long counts as disconnected.
pub const QUIET_AFTER: Duration = Duration::from_secs(30);
/// Checkpoint download chunk size, bytes.
const CHECKPOINT_CHUNK: usize = 256 << 10;

/// How the service is reached and where it writes.
#[derive(Clone, Debug)]
pub struct ServiceOptions {
    /// Address to listen on (`127.0.0.1:0` picks a free port).
    pub listen: SocketAddr,
    /// Run directory.
    pub out: PathBuf,
    /// Run name.
    pub run_id: String,
    /// Token every RPC must carry as `authorization: Bearer <token>`.
    pub auth_token: Option<String>,
}

/// The parameters actors see.
#[derive(Clone, Debug)]
enum Published {
    /// Training has not started (waiting for actors).
    NotYet,
    /// The current version.
    Version(Arc<v1::PolicyParameters>),
    /// Training is over: watch streams end.
    Finished,
}

/// One registered actor.
#[derive(Clone, Debug)]
struct ActorEntry {
    host: String,
    transport: i32,
    num_envs: usize,
    steps: u64,
    lag: u64,
    last_seen: Instant,
    connected: bool,
    /// Waited for in sync updates (cleared when it misses a deadline, set
    /// again by its next chunk).
    participating: bool,
}

/// Everything `GetStatus` reports.
#[derive(Debug)]
struct State {
    actors: BTreeMap<u32, ActorEntry>,
    phase: &'static str,
    version: u64,
    env_steps: u64,
    updates: u64,
    collected_steps: u64,
    trained_steps_per_s: f64,
    rejected: BTreeMap<&'static str, u64>,
    dropped: u64,
    recent_return: f64,
    recent_rate_error: f64,
    latest_checkpoint: u64,
    lag: (u64, f64, u64),
}

/// State shared by the handlers and the training loop.
struct Shared {
    config: Config,
    config_toml: String,
    run_id: String,
    out: PathBuf,
    started: Instant,
    inbound: mpsc::SyncSender<Inbound>,
    params: tokio::sync::watch::Sender<Published>,
    state: Mutex<State>,
}

impl Shared {
    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().expect("no handler panics while holding the state")
    }

    fn reject(&self, kind: &'static str, message: String) -> Status {
        *self.state().rejected.entry(kind).or_insert(0) += 1;
        Status::invalid_argument(message)
    }

    /// Edge validation of one chunk (see the module docs).
    fn admit(&self, m: v1::TrajectoryChunk) -> std::result::Result<TrajectoryChunk, Status> {
        let actor = m.actor_id;
        // Take the value out first: the guard must be gone before `reject`
        // locks the state again.
        let envs = self.state().actors.get(&actor).map(|a| a.num_envs);
        let Some(envs) = envs else {
            return Err(self.reject("unknown_actor", format!("unknown actor id {actor}: register first")));
        };
        let chunk = TrajectoryChunk::try_from(m).map_err(|e| self.reject(e.kind, e.to_string()))?;
        if chunk.num_envs != envs {
            return Err(
                self.reject("bad_shape", format!("chunk of {} envs; actor {actor} registered {envs}", chunk.num_envs))
            );
        }
        let current = self.state().version;
        match misfit(&chunk, self.config.ppo.num_steps, current) {
            Some(m @ Misfit::Steps { .. }) => return Err(self.reject("bad_shape", m.to_string())),
            Some(m @ Misfit::FutureVersion { .. }) => return Err(self.reject("future_version", m.to_string())),
            None => {}
        }
        let mut s = self.state();
        s.collected_steps += chunk.steps() as u64;
        if let Some(a) = s.actors.get_mut(&actor) {
            a.steps += chunk.steps() as u64;
            a.lag = current - chunk.policy_version;
            a.last_seen = Instant::now();
            a.connected = true;
            a.participating = true;
        }
        Ok(chunk)
    }
}

/// The tonic service.
struct Service(Arc<Shared>);

type BoxStream<T> = Pin<Box<dyn Stream<Item = std::result::Result<T, Status>> + Send + 'static>>;

/// A parameter stream that marks its actor disconnected when dropped (the
/// client went away).
struct Tracked {
    inner: BoxStream<v1::PolicyParameters>,
    shared: Arc<Shared>,
    actor: u32,
}

impl Stream for Tracked {
    type Item = std::result::Result<v1::PolicyParameters, Status>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        self.inner.as_mut().poll_next(cx)
    }
}

impl Drop for Tracked {
    fn drop(&mut self) {
        if let Some(a) = self.shared.state().actors.get_mut(&self.actor) {
            a.connected = false;
        }
    }
}

#[tonic::async_trait]
impl LearnerRpc for Service {
    async fn register(
        &self,
        request: Request<v1::ActorHello>,
    ) -> std::result::Result<Response<v1::Assignment>, Status> {
        let hello = request.into_inner();
        let transport = v1::Transport::try_from(hello.transport).unwrap_or(v1::Transport::Unspecified);
        if transport == v1::Transport::Shm {
            return Err(Status::failed_precondition(
                "this learner has no shared-memory data plane; use --transport grpc",
            ));
        }
        let num_envs = if hello.num_envs == 0 { self.0.config.run.envs_per_actor } else { hello.num_envs as usize };
        if num_envs > 1 << 16 {
            return Err(Status::invalid_argument(format!("num_envs {num_envs} is too large")));
        }
        let mut s = self.0.state();
        let free = |s: &State, id: u32| s.actors.get(&id).is_none_or(|a| !a.connected);
        let id = match hello.requested_id {
            Some(id) if free(&s, id) => id,
            Some(id) => return Err(Status::already_exists(format!("actor id {id} is held by a connected actor"))),
            None => (0..).find(|id| free(&s, *id)).expect("some id is free"),
        };
        let previous_steps = s.actors.get(&id).map_or(0, |a| a.steps);
        s.actors.insert(
            id,
            ActorEntry {
                host: hello.host,
                transport: v1::Transport::Grpc as i32,
                num_envs,
                steps: previous_steps,
                lag: 0,
                last_seen: Instant::now(),
                connected: true,
                participating: true,
            },
        );
        tracing::info!("actor {id} registered ({num_envs} envs)");
        Ok(Response::new(v1::Assignment {
            actor_id: id,
            run_id: self.0.run_id.clone(),
            config_toml: self.0.config_toml.clone(),
            run_seed: self.0.config.run.seed,
            policy_version: s.version,
            num_envs: num_envs as u32,
        }))
    }

    async fn push_trajectories(
        &self,
        request: Request<Streaming<v1::TrajectoryChunk>>,
    ) -> std::result::Result<Response<v1::PushSummary>, Status> {
        let mut stream = request.into_inner();
        let mut summary = v1::PushSummary::default();
        while let Some(message) = stream.next().await {
            let message = message.map_err(|e| {
                if e.code() == tonic::Code::OutOfRange || e.code() == tonic::Code::ResourceExhausted {
                    self.0.reject("oversized", format!("message too large: {}", e.message()))
                } else {
                    e
                }
            })?;
            let chunk = self.0.admit(message)?;
            let steps = chunk.steps() as u64;
            let tx = self.0.inbound.clone();
            let sent = tokio::task::spawn_blocking(move || tx.send(Inbound::Chunk(Box::new(chunk))).is_ok())
                .await
                .unwrap_or(false);
            if !sent {
                // The training loop is gone: nothing more is accepted.
                return Err(Status::unavailable("training has finished"));
            }
            summary.accepted += 1;
            summary.steps_accepted += steps;
        }
        Ok(Response::new(summary))
    }

    type WatchParametersStream = Tracked;

    async fn watch_parameters(
        &self,
        request: Request<v1::WatchRequest>,
    ) -> std::result::Result<Response<Self::WatchParametersStream>, Status> {
        let actor = request.into_inner().actor_id;
        let rx = self.0.params.subscribe();
        let inner = tokio_stream::wrappers::WatchStream::new(rx)
            .take_while(|p| !matches!(p, Published::Finished))
            .filter_map(|p| match p {
                Published::Version(v) => Some(Ok((*v).clone())),
                _ => None,
            });
        Ok(Response::new(Tracked { inner: Box::pin(inner), shared: self.0.clone(), actor }))
    }

    async fn get_status(
        &self,
        _request: Request<v1::StatusRequest>,
    ) -> std::result::Result<Response<v1::Status>, Status> {
        let s = self.0.state();
        let now = Instant::now();
        let actors = s
            .actors
            .iter()
            .map(|(id, a)| v1::ActorStatus {
                id: *id,
                host: a.host.clone(),
                transport: a.transport,
                steps: a.steps,
                lag: a.lag,
                last_seen_s_ago: now.duration_since(a.last_seen).as_secs_f64(),
                connected: a.connected && now.duration_since(a.last_seen) < QUIET_AFTER,
            })
            .collect();
        let uptime = self.0.started.elapsed().as_secs_f64();
        Ok(Response::new(v1::Status {
            run_id: self.0.run_id.clone(),
            phase: s.phase.to_owned(),
            env_steps: s.env_steps,
            total_steps: self.0.config.run.total_steps,
            updates: s.updates,
            policy_version: s.version,
            collected_steps_per_s: s.collected_steps as f64 / uptime.max(1e-9),
            trained_steps_per_s: s.trained_steps_per_s,
            actors,
            rejected: s.rejected.iter().map(|(k, v)| v1::RejectCount { reason: (*k).to_owned(), count: *v }).collect(),
            dropped_chunks: s.dropped,
            recent_episode_return: s.recent_return,
            recent_rate_error_rad_s: s.recent_rate_error,
            latest_checkpoint_step: s.latest_checkpoint,
            uptime_s: uptime,
            mode: format!("{:?}", self.0.config.run.mode).to_lowercase(),
            lag_min: s.lag.0,
            lag_mean: s.lag.1,
            lag_max: s.lag.2,
        }))
    }

    async fn list_checkpoints(
        &self,
        _request: Request<v1::ListCheckpointsRequest>,
    ) -> std::result::Result<Response<v1::CheckpointList>, Status> {
        let dir = self.0.out.join("checkpoints");
        let list = tokio::task::spawn_blocking(move || -> Result<Vec<v1::CheckpointInfo>> {
            let mut out = Vec::new();
            for (step, path) in store::list(&dir)? {
                let bytes = std::fs::read(&path).map_err(LearnerError::io("cannot read", &path))?;
                out.push(v1::CheckpointInfo {
                    step,
                    name: path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
                    size_bytes: bytes.len() as u64,
                    sha256: sha256_hex(&bytes),
                });
            }
            Ok(out)
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))?
        .map_err(|e| Status::internal(e.to_string()))?;
        Ok(Response::new(v1::CheckpointList { checkpoints: list }))
    }

    type GetCheckpointStream = BoxStream<v1::CheckpointChunk>;

    async fn get_checkpoint(
        &self,
        request: Request<v1::GetCheckpointRequest>,
    ) -> std::result::Result<Response<Self::GetCheckpointStream>, Status> {
        let dir = self.0.out.join("checkpoints");
        let which = request.into_inner().which;
        let (step, bytes) = tokio::task::spawn_blocking(move || -> std::result::Result<(u64, Vec<u8>), Status> {
            let path = match which {
                Some(v1::get_checkpoint_request::Which::Step(step)) => {
                    let list = store::list(&dir).map_err(|e| Status::internal(e.to_string()))?;
                    list.into_iter()
                        .find(|(s, _)| *s == step)
                        .map(|(_, p)| p)
                        .ok_or_else(|| Status::not_found(format!("no checkpoint at step {step}")))?
                }
                Some(v1::get_checkpoint_request::Which::Latest(_)) | None => {
                    store::latest_valid(&dir)
                        .map_err(|e| Status::internal(e.to_string()))?
                        .ok_or_else(|| Status::not_found("no checkpoint yet"))?
                        .0
                }
            };
            // Never serve a corrupt file.
            let checkpoint = store::load(&path).map_err(|e| Status::data_loss(e.to_string()))?;
            let bytes = std::fs::read(&path).map_err(|e| Status::internal(e.to_string()))?;
            Ok((checkpoint.meta.step, bytes))
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))??;
        let sha = sha256_hex(&bytes);
        let total = bytes.len() as u64;
        let chunks: Vec<std::result::Result<v1::CheckpointChunk, Status>> = bytes
            .chunks(CHECKPOINT_CHUNK)
            .enumerate()
            .map(|(i, data)| {
                Ok(v1::CheckpointChunk {
                    step,
                    offset: (i * CHECKPOINT_CHUNK) as u64,
                    total_size: total,
                    sha256: if i == 0 { sha.clone() } else { String::new() },
                    data: data.to_vec(),
                })
            })
            .collect();
        Ok(Response::new(Box::pin(tokio_stream::iter(chunks))))
    }
}

/// Hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The driver's view of the service.
struct Grpc {
    shared: Arc<Shared>,
    rx: mpsc::Receiver<Inbound>,
}

impl Transport for Grpc {
    fn recv(&mut self, timeout: Duration) -> std::result::Result<Inbound, RecvError> {
        match self.rx.recv_timeout(timeout) {
            Ok(m) => Ok(m),
            Err(mpsc::RecvTimeoutError::Timeout) => Err(RecvError::Timeout),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(RecvError::Closed),
        }
    }

    fn publish(&mut self, snapshot: PolicySnapshot) {
        self.shared.state().version = snapshot.version;
        self.shared.params.send_replace(Published::Version(Arc::new(v1::PolicyParameters::from(&snapshot))));
    }

    fn participants(&self) -> Vec<u32> {
        let s = self.shared.state();
        let now = Instant::now();
        s.actors
            .iter()
            .filter(|(_, a)| a.connected && a.participating && now.duration_since(a.last_seen) < QUIET_AFTER)
            .map(|(id, _)| *id)
            .collect()
    }

    fn left_out(&mut self, actors: &[u32]) {
        let mut s = self.shared.state();
        for id in actors {
            if let Some(a) = s.actors.get_mut(id) {
                a.participating = false;
            }
        }
    }
}

/// Checks `authorization: Bearer <token>` on every request when a token is
/// configured.
#[derive(Clone)]
struct Auth(Option<Arc<str>>);

impl tonic::service::Interceptor for Auth {
    fn call(&mut self, request: Request<()>) -> std::result::Result<Request<()>, Status> {
        let Some(token) = &self.0 else { return Ok(request) };
        let given = request.metadata().get("authorization").and_then(|v| v.to_str().ok());
        match given.and_then(|v| v.strip_prefix("Bearer ")) {
            Some(t) if t == &**token => Ok(request),
            _ => Err(Status::unauthenticated("missing or wrong auth token")),
        }
    }
}

/// A running service: the server task, its runtime, and the learner side
/// of its channels.
struct Running {
    shared: Arc<Shared>,
    inbound: mpsc::Receiver<Inbound>,
    runtime: tokio::runtime::Runtime,
    server: tokio::task::JoinHandle<std::io::Result<()>>,
    shutdown: tokio::sync::oneshot::Sender<()>,
    addr: SocketAddr,
}

impl Running {
    /// Binds and starts serving `config` for a learner at (version, step,
    /// updates).
    fn start(config: &Config, counters: (u64, u64, u64), options: &ServiceOptions) -> Result<Running> {
        let io = |action| LearnerError::io(action, &options.out);
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .thread_name("eeac-grpc")
            .build()
            .map_err(io("cannot start the gRPC runtime for"))?;
        let listener = std::net::TcpListener::bind(options.listen).map_err(io("cannot listen for"))?;
        listener.set_nonblocking(true).map_err(io("cannot listen for"))?;
        let addr = listener.local_addr().map_err(io("cannot listen for"))?;
        let (inbound_tx, inbound) = mpsc::sync_channel(config.run.actors.max(1) * 2 + 4);
        let (params, _) = tokio::sync::watch::channel(Published::NotYet);
        let shared = Arc::new(Shared {
            config_toml: config.to_toml_string(),
            config: config.clone(),
            run_id: options.run_id.clone(),
            out: options.out.clone(),
            started: Instant::now(),
            inbound: inbound_tx,
            params,
            state: Mutex::new(State {
                actors: BTreeMap::new(),
                phase: "waiting_for_actors",
                version: counters.0,
                env_steps: counters.1,
                updates: counters.2,
                collected_steps: 0,
                trained_steps_per_s: 0.0,
                rejected: BTreeMap::new(),
                dropped: 0,
                recent_return: f64::NAN,
                recent_rate_error: f64::NAN,
                latest_checkpoint: store::list(&options.out.join("checkpoints"))?.last().map_or(0, |(s, _)| *s),
                lag: (0, 0.0, 0),
            }),
        });
        let (shutdown, shutdown_rx) = tokio::sync::oneshot::channel::<()>();
        let server = {
            let shared = shared.clone();
            let auth = Auth(options.auth_token.as_deref().map(Arc::from));
            runtime.spawn(async move {
                let listener = tokio::net::TcpListener::from_std(listener)?;
                // TcpIncoming with nodelay: without it unary calls wait ~40 ms
                // for Nagle's algorithm.
                let incoming = tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true));
                let (health_reporter, health) = tonic_health::server::health_reporter();
                health_reporter.set_serving::<LearnerServer<Service>>().await;
                let svc = LearnerServer::new(Service(shared))
                    .max_decoding_message_size(MAX_MESSAGE_BYTES)
                    .max_encoding_message_size(MAX_MESSAGE_BYTES);
                tonic::transport::Server::builder()
                    .add_service(health)
                    .add_service(tonic::service::interceptor::InterceptedService::new(svc, auth))
                    .serve_with_incoming_shutdown(incoming, async {
                        let _ = shutdown_rx.await;
                    })
                    .await
                    .map_err(std::io::Error::other)
            })
        };
        Ok(Running { shared, inbound, runtime, server, shutdown, addr })
    }

    /// Ends watch streams, stops the server and its runtime.
    fn stop(self, phase: &'static str) {
        self.shared.state().phase = phase;
        self.shared.params.send_replace(Published::Finished);
        drop(self.inbound);
        // Let watch streams close before the server goes.
        std::thread::sleep(Duration::from_millis(100));
        let _ = self.shutdown.send(());
        let server = self.server;
        let _ = self.runtime.block_on(async { tokio::time::timeout(Duration::from_secs(5), server).await });
        self.runtime.shutdown_timeout(Duration::from_secs(1));
    }
}

/// Serves the learner and trains until `run.total_steps` or `stop`. Calls
/// `on_listen` with the bound address once the port is open (so a launcher
/// can learn an OS-chosen port), and `observe` after every update. Returns
/// when training is over; the caller writes the final checkpoint.
pub fn serve(
    learner: &mut Learner,
    options: &ServiceOptions,
    stop: &AtomicBool,
    on_listen: &mut dyn FnMut(SocketAddr),
    observe: &mut dyn FnMut(&UpdateReport),
) -> Result<LoopSummary> {
    let config = learner.config().clone();
    let running = Running::start(&config, (learner.version(), learner.global_step(), learner.updates()), options)?;
    let shared = running.shared.clone();
    on_listen(running.addr);

    // Sync runs start only when the planned actors have joined, so that the
    // first batch already has every actor's chunk.
    let wanted = config.run.actors;
    while shared.state().actors.values().filter(|a| a.connected).count() < wanted && !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(20));
    }
    shared.state().phase = "training";
    let Running { shared: _, inbound, runtime, server, shutdown, addr } = running;
    let mut transport = Grpc { shared: shared.clone(), rx: inbound };
    let run_id = options.run_id.clone();
    let result = driver::run(&config, learner, &mut transport, &options.out, &run_id, stop, &mut |r| {
        {
            let mut s = shared.state();
            s.env_steps = r.stats.global_step;
            s.updates += 1;
            s.trained_steps_per_s = r.steps_per_s;
            s.dropped += r.dropped as u64;
            if let Some(v) = r.episodic_return {
                s.recent_return = v;
            }
            if let Some(v) = r.rate_error_rad_s {
                s.recent_rate_error = v;
            }
            if let Some(c) = r.checkpoint_step {
                s.latest_checkpoint = c;
            }
            s.lag = r.lag;
        }
        observe(r);
    });
    let Grpc { rx: inbound, .. } = transport;
    let phase = if stop.load(Ordering::SeqCst) { "stopping" } else { "finished" };
    Running { shared, inbound, runtime, server, shutdown, addr }.stop(phase);
    result
}

/// Ingest capacity: `actors` synthetic clients each stream `chunks` copies of
/// a pre-built valid chunk to a service that only validates and queues
/// (nothing trains); returns environment steps per second received.
pub fn measure_ingest(config: &Config, actors: usize, chunks: usize, chunk: &TrajectoryChunk) -> Result<f64> {
    let out = std::env::temp_dir().join(format!("eeac-ingest-{}", std::process::id()));
    let options = ServiceOptions {
        listen: SocketAddr::from(([127, 0, 0, 1], 0)),
        out: out.clone(),
        run_id: "ingest".into(),
        auth_token: None,
    };
    let mut config = config.clone();
    config.run.actors = actors;
    let running = Running::start(&config, (0, 0, 0), &options)?;
    let url = format!("http://{}", running.addr);
    let wire = v1::TrajectoryChunk::from(chunk);
    let steps = chunk.steps() as u64;
    let client_rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(LearnerError::io("cannot start a runtime for", &out))?;
    let clients = client_rt.block_on(async {
        let mut ids = Vec::new();
        for _ in 0..actors {
            let mut c = v1::learner_client::LearnerClient::connect(url.clone())
                .await
                .map_err(|e| LearnerError::BadChunk { actor: 0, reason: e.to_string() })?
                .max_encoding_message_size(MAX_MESSAGE_BYTES);
            let hello = v1::ActorHello {
                host: "bench".into(),
                transport: v1::Transport::Grpc as i32,
                num_envs: chunk.num_envs as u32,
                requested_id: None,
            };
            let id = c
                .register(hello)
                .await
                .map_err(|e| LearnerError::BadChunk { actor: 0, reason: e.to_string() })?
                .into_inner()
                .actor_id;
            ids.push((c, id));
        }
        Ok::<_, LearnerError>(ids)
    })?;
    let total = actors * chunks;
    let start = Instant::now();
    let sender = std::thread::spawn(move || {
        client_rt.block_on(async move {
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
    let mut received = 0u64;
    for _ in 0..total {
        match running.inbound.recv_timeout(Duration::from_secs(30)) {
            Ok(Inbound::Chunk(c)) => received += c.steps() as u64,
            Ok(Inbound::Failed { .. }) | Err(_) => break,
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let _ = sender.join();
    running.stop("finished");
    let _ = std::fs::remove_dir_all(&out);
    if received != total as u64 * steps {
        return Err(LearnerError::BadChunk {
            actor: 0,
            reason: format!("received {received} of {} steps", total as u64 * steps),
        });
    }
    Ok(received as f64 / seconds)
}
