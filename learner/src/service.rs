//! The learner as a gRPC service (`eeac learner`): actors register, stream
//! chunks and follow parameter versions; users query status and download
//! checkpoints. The control plane is this service; the data plane is
//! `PushTrajectories`/`WatchParameters` for `grpc` actors and the iceoryx2
//! services of [`eeac_shm`] for `shm` actors on this host. Both feed the same
//! queue, so one run may mix them.
//!
//! The shared-memory plane is created when the service starts; where it
//! cannot be (no `/dev/shm`), the learner serves gRPC only and refuses shm
//! registrations with the reason. An shm actor must present this host's
//! [`eeac_shm::host_key`]; any other gets `FAILED_PRECONDITION` at once. A
//! thread receives shm chunks (sleeping on the plane's event, not polling),
//! and every [`TEND_EVERY`] tends the plane: new subscribers get the current
//! version, and an shm actor whose node has died or left is marked
//! disconnected (sync updates stop waiting for it).
//!
//! Serving: the service port speaks plaintext gRPC, or TLS when
//! [`ServiceOptions::tls`] is set ([`crate::tls`]; mutual TLS with a client
//! CA). The health service (`grpc.health.v1`) answers there and, with
//! [`ServiceOptions::health_listen`], alone on a second port in plaintext
//! and without the token, for probes that can present neither (Kubernetes'
//! native gRPC probes). [`ServiceOptions::metrics_listen`] adds the
//! Prometheus endpoint of [`crate::metrics`]. All of them run on the same
//! runtime and stop with the service.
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
//! its stream with `INVALID_ARGUMENT` and is counted in the status by reason;
//! over shm, where there is no stream to end, it is counted and logged.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use eeac_common::Config;
use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_proto::v1;
use eeac_proto::v1::learner_server::{Learner as LearnerRpc, LearnerServer};
use tokio_stream::Stream;
use tonic::{Request, Response, Status, Streaming};

use crate::driver::{self, Inbound, LoopSummary, UpdateReport};
use crate::error::{LearnerError, Result};
pub use crate::tls::ServerTls;
use crate::{Learner, store};

/// Largest message the service accepts, bytes (a chunk of 64 envs × 500
/// steps is about 2.5 MB); clients use the same limit.
pub const MAX_MESSAGE_BYTES: usize = eeac_proto::client::MAX_MESSAGE_BYTES;
/// An actor not heard from for this long counts as disconnected.
pub const QUIET_AFTER: Duration = Duration::from_secs(30);
/// How often the shared-memory plane is tended (new subscribers, dead
/// nodes).
pub const TEND_EVERY: Duration = Duration::from_millis(250);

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
    /// Offer the shared-memory data plane to actors on this host.
    pub shm: bool,
    /// A second address serving only the gRPC health service, in plaintext
    /// and without a token, for probes that cannot present either.
    pub health_listen: Option<SocketAddr>,
    /// TLS on the service port (`None`: plaintext).
    pub tls: Option<ServerTls>,
    /// Serve Prometheus metrics over HTTP on this address ([`crate::metrics`]).
    pub metrics_listen: Option<SocketAddr>,
    /// After training, keep answering status, checkpoint and
    /// `WatchCheckpoints` calls for this long (registrations are refused).
    pub linger: Duration,
    /// After training, keep serving while `WatchCheckpoints` streams are
    /// open (followers still downloading), for at most this long.
    pub follower_wait: Duration,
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
    /// When it registered.
    registered: Instant,
    /// Whether its shm node has been seen alive since it registered.
    shm_seen: bool,
}

impl ActorEntry {
    /// Whether it moves its data over shared memory.
    fn is_shm(&self) -> bool {
        self.transport == v1::Transport::Shm as i32
    }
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
    /// The newest evaluation a follower reported.
    evaluation: Option<v1::Evaluation>,
    /// Actors connected when training started (0 while waiting).
    started_with_actors: usize,
}

impl State {
    /// Connected shm actors, not counting `except`.
    fn connected_shm_actors(&self, except: Option<u32>) -> usize {
        self.actors.iter().filter(|(id, a)| a.connected && a.is_shm() && Some(**id) != except).count()
    }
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
    /// The shared-memory plane, or why there is none.
    shm: std::result::Result<Arc<eeac_shm::LearnerPlane>, String>,
    /// This host's [`eeac_shm::host_key`].
    host_key: Option<String>,
    /// The newest snapshot, for the final shm message.
    last: Mutex<Option<PolicySnapshot>>,
    /// What `/metrics` accumulates between scrapes.
    metrics: crate::metrics::Metrics,
    /// Checkpoint announcements (see [`Ledger`]).
    ledger: tokio::sync::watch::Sender<Ledger>,
    /// Open `WatchCheckpoints` streams.
    followers: AtomicUsize,
}

impl Shared {
    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().expect("no handler panics while holding the state")
    }
}

/// The tonic service.
struct Service(Arc<Shared>);

type BoxStream<T> = Pin<Box<dyn Stream<Item = std::result::Result<T, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl LearnerRpc for Service {
    async fn register(
        &self,
        request: Request<v1::ActorHello>,
    ) -> std::result::Result<Response<v1::Assignment>, Status> {
        self.0.register(request.into_inner()).map(Response::new)
    }

    async fn push_trajectories(
        &self,
        request: Request<Streaming<v1::TrajectoryChunk>>,
    ) -> std::result::Result<Response<v1::PushSummary>, Status> {
        self.0.push_trajectories(request.into_inner()).await.map(Response::new)
    }

    type WatchParametersStream = grpc_plane::Tracked;

    async fn watch_parameters(
        &self,
        request: Request<v1::WatchRequest>,
    ) -> std::result::Result<Response<Self::WatchParametersStream>, Status> {
        Ok(Response::new(grpc_plane::watch_parameters(&self.0, request.into_inner().actor_id)))
    }

    async fn get_status(
        &self,
        _request: Request<v1::StatusRequest>,
    ) -> std::result::Result<Response<v1::Status>, Status> {
        Ok(Response::new(self.0.status()))
    }

    async fn report_evaluation(
        &self,
        request: Request<v1::Evaluation>,
    ) -> std::result::Result<Response<v1::ReportEvaluationReply>, Status> {
        self.0.report_evaluation(request.into_inner())?;
        Ok(Response::new(v1::ReportEvaluationReply {}))
    }

    async fn list_checkpoints(
        &self,
        _request: Request<v1::ListCheckpointsRequest>,
    ) -> std::result::Result<Response<v1::CheckpointList>, Status> {
        self.0.list_checkpoints().await.map(Response::new)
    }

    type GetCheckpointStream = BoxStream<v1::CheckpointChunk>;

    async fn get_checkpoint(
        &self,
        request: Request<v1::GetCheckpointRequest>,
    ) -> std::result::Result<Response<Self::GetCheckpointStream>, Status> {
        self.0.get_checkpoint(request.into_inner().which).await.map(Response::new)
    }

    type WatchCheckpointsStream = BoxStream<v1::CheckpointEvent>;

    async fn watch_checkpoints(
        &self,
        request: Request<v1::WatchCheckpointsRequest>,
    ) -> std::result::Result<Response<Self::WatchCheckpointsStream>, Status> {
        Ok(Response::new(checkpoints::watch_checkpoints(&self.0, request.into_inner().after_step)))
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
    /// The shm receiving thread and its stop flag.
    shm_thread: Option<(std::thread::JoinHandle<()>, Arc<AtomicBool>)>,
}

impl Running {
    /// Binds and starts serving `config` for a learner at (version, step,
    /// updates).
    fn start(config: &Config, counters: (u64, u64, u64), options: &ServiceOptions) -> Result<Running> {
        let io = |action| LearnerError::io(action, &options.out);
        // TLS material is checked before anything starts.
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = options.tls.as_ref().map(ServerTls::config).transpose()? {
            builder = builder.tls_config(tls).map_err(|e| LearnerError::Tls(e.to_string()))?;
        }
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .thread_name("eeac-grpc")
            .build()
            .map_err(io("cannot start the gRPC runtime for"))?;
        let listener = std::net::TcpListener::bind(options.listen).map_err(io("cannot listen for"))?;
        listener.set_nonblocking(true).map_err(io("cannot listen for"))?;
        let addr = listener.local_addr().map_err(io("cannot listen for"))?;
        let health_listener = match options.health_listen {
            Some(at) => {
                let l = std::net::TcpListener::bind(at).map_err(io("cannot listen (health) for"))?;
                l.set_nonblocking(true).map_err(io("cannot listen (health) for"))?;
                Some(l)
            }
            None => None,
        };
        let metrics_listener = match options.metrics_listen {
            Some(at) => {
                let l = std::net::TcpListener::bind(at).map_err(io("cannot listen (metrics) for"))?;
                l.set_nonblocking(true).map_err(io("cannot listen (metrics) for"))?;
                Some(l)
            }
            None => None,
        };
        let (inbound_tx, inbound) = mpsc::sync_channel(config.run.actors.max(1) * 2 + 4);
        let (params, _) = tokio::sync::watch::channel(Published::NotYet);
        // The backlog of a resumed run: every file that verifies.
        let (ledger, _) = tokio::sync::watch::channel(Ledger::of(&options.out.join("checkpoints"))?);
        let shm = if options.shm {
            eeac_shm::LearnerPlane::create(&options.run_id).map(Arc::new).map_err(|e| e.to_string())
        } else {
            Err("disabled with --no-shm".to_owned())
        };
        if let Err(why) = &shm
            && options.shm
        {
            tracing::warn!("serving gRPC actors only: {why}");
        }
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
                evaluation: None,
                started_with_actors: 0,
            }),
            shm,
            host_key: eeac_shm::host_key(),
            last: Mutex::new(None),
            metrics: crate::metrics::Metrics::new(),
            ledger,
            followers: AtomicUsize::new(0),
        });
        let shm_thread = match &shared.shm {
            Ok(plane) => {
                let (shared, plane, stop) = (shared.clone(), plane.clone(), Arc::new(AtomicBool::new(false)));
                let flag = stop.clone();
                let thread = std::thread::Builder::new()
                    .name("eeac-shm".into())
                    .spawn(move || shm_thread(&shared, &plane, &flag))
                    .map_err(io("cannot start the shared-memory thread for"))?;
                Some((thread, stop))
            }
            Err(_) => None,
        };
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
                let mut health_shutdown = None;
                let mut metrics_shutdown = None;
                if let Some(l) = metrics_listener {
                    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
                    metrics_shutdown = Some(tx);
                    let listener = tokio::net::TcpListener::from_std(l)?;
                    let shared = shared.clone();
                    let render = Arc::new(move || shared.metrics.render(&shared.metrics_snapshot()));
                    tokio::spawn(crate::metrics::serve(listener, render, async {
                        let _ = rx.await;
                    }));
                }
                if let Some(l) = health_listener {
                    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
                    health_shutdown = Some(tx);
                    let incoming = tonic::transport::server::TcpIncoming::from(tokio::net::TcpListener::from_std(l)?)
                        .with_nodelay(Some(true));
                    let only_health = tonic_health::pb::health_server::HealthServer::new(
                        tonic_health::server::HealthService::from_health_reporter(health_reporter.clone()),
                    );
                    tokio::spawn(
                        tonic::transport::Server::builder().add_service(only_health).serve_with_incoming_shutdown(
                            incoming,
                            async {
                                let _ = rx.await;
                            },
                        ),
                    );
                }
                let svc = LearnerServer::new(Service(shared))
                    .max_decoding_message_size(MAX_MESSAGE_BYTES)
                    .max_encoding_message_size(MAX_MESSAGE_BYTES);
                builder
                    .add_service(health)
                    .add_service(tonic::service::interceptor::InterceptedService::new(svc, auth))
                    .serve_with_incoming_shutdown(incoming, async {
                        let _ = shutdown_rx.await;
                    })
                    .await
                    .map_err(std::io::Error::other)?;
                drop((health_shutdown, metrics_shutdown));
                Ok(())
            })
        };
        Ok(Running { shared, inbound, runtime, server, shutdown, addr, shm_thread })
    }

    /// Ends watch streams and tells shm actors training is over, stops the
    /// server, its runtime and the shm thread.
    fn stop(self, phase: &'static str) {
        self.end_training(phase);
        self.shut_down();
    }

    /// Sets the final phase, ends parameter streams and tells shm actors
    /// training is over; the server goes on answering.
    fn end_training(&self, phase: &'static str) {
        self.shared.state().phase = phase;
        self.shared.params.send_replace(Published::Finished);
        if let (Ok(plane), Some(last)) = (&self.shared.shm, self.shared.last.lock().expect("no panics").as_ref()) {
            if let Err(e) = plane.publish(last, true) {
                tracing::warn!("cannot tell shm actors that training is over: {e}");
            }
            // An actor that registered just before the end may subscribe
            // after that message went out; iceoryx2 hands it the message
            // (history 1) when the publisher next updates its connections,
            // so keep doing that until every shm actor is subscribed, for at
            // most a second.
            let deadline = Instant::now() + Duration::from_secs(1);
            while plane.parameter_subscribers() < self.shared.state().connected_shm_actors(None)
                && Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(20));
                let _ = plane.tend();
            }
            let _ = plane.tend();
        }
    }

    /// Stops the server, its runtime and the shm thread (`WatchCheckpoints`
    /// streams end).
    fn shut_down(self) {
        self.shared.close_ledger();
        drop(self.inbound);
        if let Some((thread, stop)) = self.shm_thread {
            stop.store(true, Ordering::SeqCst);
            let _ = thread.join();
        }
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
/// can learn an OS-chosen port), and `observe` after every update.
///
/// When training is over (whatever the loop returned) it writes the final
/// checkpoint and announces it, then the end of the run, to
/// `WatchCheckpoints` subscribers; then it goes on answering for
/// [`ServiceOptions::linger`], and while followers' streams are open for at
/// most [`ServiceOptions::follower_wait`] (a new interrupt ends the wait).
/// Returns the loop's summary and the final checkpoint's path.
pub fn serve(
    learner: &mut Learner,
    options: &ServiceOptions,
    stop: &AtomicBool,
    on_listen: &mut dyn FnMut(SocketAddr),
    observe: &mut dyn FnMut(&UpdateReport),
) -> Result<(LoopSummary, PathBuf)> {
    let config = learner.config().clone();
    let running = Running::start(&config, (learner.version(), learner.global_step(), learner.updates()), options)?;
    let shared = running.shared.clone();
    on_listen(running.addr);

    wait_for_actors(&shared, &config, stop);
    let Running { shared: _, inbound, runtime, server, shutdown, addr, shm_thread } = running;
    let mut transport = Grpc { shared: shared.clone(), rx: inbound };
    let run_id = options.run_id.clone();
    let result = driver::run(&config, learner, &mut transport, &options.out, &run_id, stop, &mut |r| {
        shared.record_update(r);
        if let Some(c) = r.checkpoint_step {
            shared.announce(c);
        }
        observe(r);
    });
    let Grpc { rx: inbound, .. } = transport;
    let stopped = stop.load(Ordering::SeqCst);
    let phase = if stopped { "stopping" } else { "finished" };
    let running = Running { shared, inbound, runtime, server, shutdown, addr, shm_thread };
    let written = store::write_atomic(&options.out.join("checkpoints"), &learner.checkpoint(&run_id));
    let step = learner.global_step();
    if written.is_ok() {
        running.shared.state().latest_checkpoint = step;
        running.shared.announce(step);
    }
    running.end_training(phase);
    let completed = result.is_ok() && written.is_ok() && step >= config.run.total_steps;
    running.shared.announce_end(step, completed);
    linger(&running.shared, options, stop, stopped);
    running.shut_down();
    let path = written?;
    Ok((result?, path))
}

mod lifecycle;
mod shm_thread;
use lifecycle::{linger, wait_for_actors};
use shm_thread::shm_thread;

mod admission;
mod checkpoints;
mod grpc_plane;
mod ingest_bench;
mod status;
mod transport;
use checkpoints::Ledger;
pub use checkpoints::sha256_hex;
pub use ingest_bench::{measure_ingest, measure_shm_ingest};
use transport::Grpc;
