//! Starting and stopping the service: the runtime, the listeners, the
//! tonic server (token check, health service, also alone on a port of its
//! own), the `/metrics` endpoint and the shm thread; at the end, telling
//! actors training is over and shutting all of it down.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use eeac_common::Config;
use eeac_proto::v1::learner_server::LearnerServer;
use tokio::sync::oneshot;

use super::auth::Auth;
use super::checkpoints::Ledger;
use super::rpc::Service;
use super::shm_thread::shm_thread;
use super::{MAX_MESSAGE_BYTES, Published, ServeLimits, ServerTls, ServiceOptions, Shared, State};
use crate::driver::Inbound;
use crate::error::{LearnerError, Result};
use crate::store;

/// A running service: the server task, its runtime, and the learner side
/// of its channels.
pub(super) struct Running {
    pub(super) shared: Arc<Shared>,
    pub(super) inbound: mpsc::Receiver<Inbound>,
    pub(super) runtime: tokio::runtime::Runtime,
    pub(super) server: tokio::task::JoinHandle<std::io::Result<()>>,
    pub(super) shutdown: oneshot::Sender<()>,
    pub(super) addr: SocketAddr,
    /// The shm receiving thread and its stop flag.
    pub(super) shm_thread: Option<(std::thread::JoinHandle<()>, Arc<AtomicBool>)>,
}

/// The ports the service listens on, bound before anything starts.
struct Listeners {
    service: std::net::TcpListener,
    health: Option<std::net::TcpListener>,
    metrics: Option<std::net::TcpListener>,
}

impl Running {
    /// Binds and starts serving `config` for a learner at (version, step,
    /// updates).
    pub(super) fn start(config: &Config, counters: (u64, u64, u64), options: &ServiceOptions) -> Result<Running> {
        let io = |action| LearnerError::io(action, &options.out);
        // TLS material is checked before anything starts.
        let mut builder = options.limits.apply(tonic::transport::Server::builder());
        if let Some(tls) = options.tls.as_ref().map(ServerTls::config).transpose()? {
            builder = builder.tls_config(tls).map_err(|e| LearnerError::Tls(e.to_string()))?;
        }
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .thread_name("eeac-grpc")
            .build()
            .map_err(io("cannot start the gRPC runtime for"))?;
        let service = bind(options.listen, "cannot listen for", &options.out)?;
        let addr = service.local_addr().map_err(io("cannot listen for"))?;
        let bind_optional = |at: Option<SocketAddr>, action| at.map(|at| bind(at, action, &options.out)).transpose();
        let listeners = Listeners {
            service,
            health: bind_optional(options.health_listen, "cannot listen (health) for")?,
            metrics: bind_optional(options.metrics_listen, "cannot listen (metrics) for")?,
        };
        let (inbound_tx, inbound) = mpsc::sync_channel(config.run.actors.max(1) * 2 + 4);
        let shared = Arc::new(shared(config, counters, options, inbound_tx)?);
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
        let (shutdown, shutdown_rx) = oneshot::channel::<()>();
        let auth = Auth::new(options.auth_token.as_deref());
        let limits = options.limits.clone();
        let server = runtime.spawn(serve_rpc(shared.clone(), builder, auth, listeners, limits, shutdown_rx));
        Ok(Running { shared, inbound, runtime, server, shutdown, addr, shm_thread })
    }

    /// Ends watch streams and tells shm actors training is over, stops the
    /// server, its runtime and the shm thread.
    pub(super) fn stop(self, phase: &'static str) {
        self.end_training(phase);
        self.shut_down();
    }

    /// Sets the final phase, ends parameter streams and tells shm actors
    /// training is over; the server goes on answering.
    pub(super) fn end_training(&self, phase: &'static str) {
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
    pub(super) fn shut_down(self) {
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

/// A non-blocking listener on `at` (`action` names the failure, against
/// the run directory `out`).
fn bind(at: SocketAddr, action: &'static str, out: &Path) -> Result<std::net::TcpListener> {
    let l = std::net::TcpListener::bind(at).map_err(LearnerError::io(action, out))?;
    l.set_nonblocking(true).map_err(LearnerError::io(action, out))?;
    Ok(l)
}

/// The state of a service starting for a learner at `counters` (version,
/// step, updates): the channels, the checkpoint ledger of a resumed run and
/// the shared-memory plane (or why there is none).
fn shared(
    config: &Config,
    counters: (u64, u64, u64),
    options: &ServiceOptions,
    inbound: mpsc::SyncSender<Inbound>,
) -> Result<Shared> {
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
    Ok(Shared {
        config_toml: config.to_toml_string(),
        config: config.clone(),
        run_id: options.run_id.clone(),
        out: options.out.clone(),
        started: Instant::now(),
        inbound,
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
            writes: crate::driver::WriteFailures::default(),
        }),
        shm,
        host_key: eeac_shm::host_key(),
        last: Mutex::new(None),
        metrics: crate::metrics::Metrics::new(),
        ledger,
        followers: AtomicUsize::new(0),
        listing: Arc::default(),
    })
}

/// Serves the Learner and health services on the service port until
/// `shutdown`, and the health-only and metrics ports while it does.
async fn serve_rpc(
    shared: Arc<Shared>,
    mut builder: tonic::transport::Server,
    auth: Auth,
    listeners: Listeners,
    limits: ServeLimits,
    shutdown: oneshot::Receiver<()>,
) -> std::io::Result<()> {
    let incoming = limits.incoming(tokio::net::TcpListener::from_std(listeners.service)?, "gRPC");
    let (health_reporter, health) = tonic_health::server::health_reporter();
    health_reporter.set_serving::<LearnerServer<Service>>().await;
    // Held while the service serves: dropping them stops the other ports.
    let metrics_shutdown = listeners.metrics.map(|l| serve_metrics(l, shared.clone())).transpose()?;
    let health_shutdown = listeners.health.map(|l| serve_health(l, &health_reporter, &limits)).transpose()?;
    let svc = LearnerServer::new(Service(shared))
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    builder
        .add_service(health)
        .add_service(tonic::service::interceptor::InterceptedService::new(svc, auth))
        .serve_with_incoming_shutdown(incoming, async {
            let _ = shutdown.await;
        })
        .await
        .map_err(std::io::Error::other)?;
    drop((health_shutdown, metrics_shutdown));
    Ok(())
}

/// The `/metrics` endpoint on `listener`, until the returned sender is
/// dropped.
fn serve_metrics(listener: std::net::TcpListener, shared: Arc<Shared>) -> std::io::Result<oneshot::Sender<()>> {
    let (tx, rx) = oneshot::channel::<()>();
    let listener = tokio::net::TcpListener::from_std(listener)?;
    let render = Arc::new(move || shared.metrics.render(&shared.metrics_snapshot()));
    tokio::spawn(crate::metrics::serve(listener, render, crate::metrics::EndpointLimits::default(), async {
        let _ = rx.await;
    }));
    Ok(tx)
}

/// The health service alone on `listener` (plaintext, no token), until the
/// returned sender is dropped.
fn serve_health(
    listener: std::net::TcpListener,
    reporter: &tonic_health::server::HealthReporter,
    limits: &ServeLimits,
) -> std::io::Result<oneshot::Sender<()>> {
    let (tx, rx) = oneshot::channel::<()>();
    let only_health = tonic_health::pb::health_server::HealthServer::new(
        tonic_health::server::HealthService::from_health_reporter(reporter.clone()),
    );
    tokio::spawn(
        limits.apply(tonic::transport::Server::builder()).add_service(only_health).serve_with_incoming_shutdown(
            limits.incoming(tokio::net::TcpListener::from_std(listener)?, "health"),
            async {
                let _ = rx.await;
            },
        ),
    );
    Ok(tx)
}
