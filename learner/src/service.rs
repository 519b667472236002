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
//!
//! Where things are: this file holds [`ServiceOptions`], the state the
//! handlers and the training loop share, and [`serve`], the run from start
//! to end. Each concern has a file of its own under `service/`:
//!
//! | file | its one job |
//! | --- | --- |
//! | `rpc.rs` | the tonic `Learner` trait: each RPC handed to its concern |
//! | `admission.rs` | registration and the edge validation of chunks from both planes |
//! | `grpc_plane.rs` | `PushTrajectories` in, `WatchParameters` out |
//! | `shm_thread.rs` | the thread receiving shm chunks and tending the plane |
//! | `transport.rs` | the training loop's view: the queue, broadcast over both planes |
//! | `status.rs` | `GetStatus`, the `/metrics` snapshot, `ReportEvaluation` |
//! | `checkpoints.rs` | listing, download and `WatchCheckpoints` announcements |
//! | `auth.rs` | the bearer-token check |
//! | `server.rs` | starting and stopping the runtime, ports, servers and threads |
//! | `lifecycle.rs` | waiting for actors before training, lingering after it |
//! | `ingest_bench.rs` | the ingest benchmarks of `eeac bench` |

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use eeac_common::Config;
use eeac_common::rollout::PolicySnapshot;
use eeac_proto::v1;
use tokio_stream::Stream;
use tonic::Status;

use crate::driver::{self, Inbound, LoopSummary, UpdateReport};
use crate::error::Result;
use crate::{Learner, store};

mod admission;
mod auth;
mod checkpoints;
mod grpc_plane;
mod ingest_bench;
mod lifecycle;
pub mod limits;
mod listing;
mod rpc;
mod server;
mod shm_thread;
mod status;
mod transport;

pub use crate::tls::ServerTls;
pub use checkpoints::sha256_hex;
pub use ingest_bench::{measure_ingest, measure_shm_ingest};
pub use limits::ServeLimits;

use checkpoints::Ledger;
use lifecycle::{linger, wait_for_actors};
use server::Running;
use transport::Grpc;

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
    /// Bounds on connections, streams and idle peers ([`limits`]).
    pub limits: ServeLimits,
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
    /// Failed writes of the run's files.
    writes: driver::WriteFailures,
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
    /// What `ListCheckpoints` knows of each file ([`listing`]).
    listing: Arc<listing::Listing>,
}

impl Shared {
    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().expect("no handler panics while holding the state")
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = std::result::Result<T, Status>> + Send + 'static>>;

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

    if learner.global_step() >= config.run.total_steps {
        return serve_complete(learner, options, &config, running, stop);
    }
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
    // The loop's error first: it says why the run stopped.
    if let (Err(_), Err(e)) = (&result, &written) {
        tracing::warn!("no final checkpoint: {e}");
    }
    let summary = result?;
    Ok((summary, written?))
}

/// A resumed run that has already reached `run.total_steps`: there is
/// nothing to train, so no actor is waited for (one that registers is told
/// that training is over). The service answers status and checkpoint calls
/// for [`ServiceOptions::linger`] and while followers are connected, as
/// after any run, then stops. Returns an empty summary and the checkpoint
/// the run was resumed from, which is its final one; nothing is rewritten.
fn serve_complete(
    learner: &Learner,
    options: &ServiceOptions,
    config: &Config,
    running: Running,
    stop: &AtomicBool,
) -> Result<(LoopSummary, PathBuf)> {
    let step = learner.global_step();
    let lingering = if options.linger.is_zero() {
        "exiting".to_owned()
    } else {
        format!("serving its checkpoints for {:.0} s (--linger-s)", options.linger.as_secs_f64())
    };
    // A warning, so that it shows at the default log level: whoever resumed
    // the run expected training.
    tracing::warn!(
        "the run is already complete: step {step} of run.total_steps = {}; nothing to train, {lingering}",
        config.run.total_steps
    );
    running.shared.state().latest_checkpoint = step;
    running.end_training("finished");
    running.shared.announce_end(step, true);
    linger(&running.shared, options, stop, stop.load(Ordering::SeqCst));
    running.shut_down();
    let path = options.out.join("checkpoints").join(eeac_common::checkpoint::file_name(step));
    Ok((LoopSummary { steps: 0, seconds: 0.0 }, path))
}
