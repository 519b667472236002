//! An actor process (`eeac actor`): registers with a learner over gRPC and
//! moves its data over gRPC or shared memory.
//!
//! A session registers (receiving the run's configuration and the actor's
//! id), then either
//!
//! * **grpc**: subscribes to parameter versions with `WatchParameters` and
//!   streams chunks on one `PushTrajectories` call; the tokio runtime only
//!   moves messages; or
//! * **shm**: opens the learner's iceoryx2 services named in the assignment
//!   ([`eeac_shm::ActorPlane`]), sleeps on the parameter event and sends
//!   chunks through shared memory. The learner's liveness is read from the
//!   service's node list every [`LIVENESS_EVERY`] (a killed learner's node
//!   shows as dead); the end of training is a final parameter message.
//!
//! Rollouts run on a plain thread in both cases, sharing one loop. When
//! anything breaks (learner restarted, network gone) the session ends and a
//! new one starts after a backoff that doubles from 0.2 s to 5 s; the
//! rollout worker (environments and their random streams) survives across
//! sessions of the same run, so at most the unsent chunk is lost. When the
//! learner finishes the actor exits 0. Refusals that a retry cannot fix
//! (bad token, shm asked of a learner on another host, services this host
//! cannot see) end the actor with the learner's reason.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use eeac_common::Config;
use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_common::train::SyncMode;
use eeac_proto::client::{ClientTls, ConnectError, connect};
use eeac_proto::v1;

use crate::{RolloutWorker, SnapshotBoard};

/// What can end an actor.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The learner refused or failed a call. The status is part of the
    /// message and deliberately not a `source`, so a printed chain names it
    /// once.
    #[error("learner: {0}")]
    Rpc(tonic::Status),
    /// The connection could not be made.
    #[error(transparent)]
    Connect(#[from] eeac_proto::client::ConnectError),
    /// The run's configuration or a parameter message is unusable.
    #[error("{0}")]
    Invalid(String),
    /// The simulator or policy refused its input.
    #[error(transparent)]
    Common(#[from] eeac_common::Error),
    /// The shared-memory plane failed.
    #[error(transparent)]
    Shm(#[from] eeac_shm::ShmError),
    /// The learner's shared-memory services cannot be opened from here
    /// (another host, an unshared `/dev/shm`, permissions, limits): a retry
    /// would fail the same way.
    #[error("cannot use the learner's shared memory: {0}")]
    ShmOpen(eeac_shm::ShmError),
    /// The learner's shm node went away without finishing.
    #[error("the learner's shared-memory node is gone")]
    LearnerGone,
}

impl From<tonic::Status> for ActorError {
    fn from(status: tonic::Status) -> Self {
        ActorError::Rpc(status)
    }
}

/// How often an shm actor checks that the learner's node is alive.
pub const LIVENESS_EVERY: Duration = Duration::from_secs(1);

/// Data planes an actor can use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Plane {
    /// Streaming RPCs (any host).
    Grpc,
    /// iceoryx2 shared memory (the learner's host only).
    Shm,
}

/// Where the learner is and how this actor presents itself.
#[derive(Clone, Debug)]
pub struct RemoteOptions {
    /// Learner URL, `http://host:port`, or `https://host:port` for TLS.
    pub learner: String,
    /// TLS material (see [`eeac_proto::client`]).
    pub tls: ClientTls,
    /// Environments to step (`None`: the run's `run.envs_per_actor`).
    pub num_envs: Option<usize>,
    /// Actor id to ask for.
    pub requested_id: Option<u32>,
    /// This host's name, for status.
    pub host: String,
    /// Token for `authorization: Bearer <token>`.
    pub auth_token: Option<String>,
    /// Data plane.
    pub plane: Plane,
    /// What this actor has sent so far, for the caller's progress lines.
    pub sent: Arc<SentCounters>,
}

/// Counts of the chunks an actor has handed to its data plane, across
/// sessions; the caller reads them to show progress.
#[derive(Debug, Default)]
pub struct SentCounters {
    /// Chunks sent.
    pub chunks: AtomicU64,
    /// Environment steps in those chunks.
    pub env_steps: AtomicU64,
}

/// How a session ended.
enum SessionEnd {
    /// The learner finished training.
    Finished,
    /// Stopped by the caller.
    Stopped,
}

/// Whether `e` is a refusal that a new session, or a restarted actor
/// process, would meet again: a shared-memory plane that cannot be opened
/// here, flags that cannot work (TLS files, the URL, the token's form), or
/// the learner rejecting the actor (bad arguments, a wrong token, a plane it
/// does not serve, too many actors). An id still held by a dead predecessor
/// is not one: the session is retried until the learner lets the id go.
/// Supervisors should not restart an actor that ended with one.
pub fn is_refusal(e: &ActorError) -> bool {
    match e {
        ActorError::ShmOpen(_) => true,
        ActorError::Connect(ConnectError::Tls(_) | ConnectError::BadUrl { .. } | ConnectError::BadToken(_)) => true,
        ActorError::Rpc(s) => matches!(
            s.code(),
            tonic::Code::InvalidArgument
                | tonic::Code::Unauthenticated
                | tonic::Code::FailedPrecondition
                | tonic::Code::ResourceExhausted
        ),
        _ => false,
    }
}

/// Runs the actor until the learner finishes or `stop` is set.
pub fn run(options: &RemoteOptions, stop: Arc<AtomicBool>) -> Result<(), ActorError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| ActorError::Invalid(format!("cannot start the runtime: {e}")))?;
    let mut worker: Option<(String, u32, RolloutWorker)> = None;
    let mut backoff = Duration::from_millis(200);
    loop {
        if stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        // Whether this session got as far as registering: a TLS or
        // certificate mismatch fails before that, so only then does a
        // closed connection earn the TLS hint (a session that ran and then
        // lost its connection, to a ping timeout or a restarting learner,
        // does not).
        let mut registered = false;
        match session(&runtime, options, &mut worker, &stop, &mut registered) {
            Ok(SessionEnd::Finished) | Ok(SessionEnd::Stopped) => return Ok(()),
            // Registration after the end of training.
            Err(ActorError::Rpc(s)) if s.code() == tonic::Code::OutOfRange => return Ok(()),
            // The learner refused us: retrying would be refused again.
            Err(e) if is_refusal(&e) => return Err(e),
            Err(e) => {
                let hint = match &e {
                    ActorError::Rpc(s) if !registered => eeac_proto::client::closed_hint(s).map(|h| format!(" ({h})")),
                    _ => None,
                };
                tracing::warn!(
                    "session ended: {e}{}; reconnecting in {:.1} s",
                    hint.unwrap_or_default(),
                    backoff.as_secs_f64()
                );
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        }
    }
}

/// A worker kept across sessions: the run's configuration text, the actor
/// id, and the worker.
type Kept = Option<(String, u32, RolloutWorker)>;

/// What a session's rollout thread needs.
struct Rollout {
    config: Config,
    toml: String,
    id: u32,
    num_envs: usize,
    /// A worker made now starts at the learner's current version.
    generation: u64,
    /// The previous session's worker, if it is of the same run and id.
    reuse: Option<RolloutWorker>,
    /// Where sent chunks are counted.
    sent: Arc<SentCounters>,
}

impl Rollout {
    fn new(assignment: &v1::Assignment, worker: &mut Kept, sent: &Arc<SentCounters>) -> Result<Rollout, ActorError> {
        let config = Config::from_toml_str(&assignment.config_toml)
            .map_err(|e| ActorError::Invalid(format!("the learner's configuration does not load: {e}")))?;
        let id = assignment.actor_id;
        let reuse = worker.take().filter(|(toml, wid, _)| *toml == assignment.config_toml && *wid == id).map(|w| w.2);
        Ok(Rollout {
            config,
            toml: assignment.config_toml.clone(),
            id,
            num_envs: assignment.num_envs as usize,
            generation: assignment.policy_version,
            reuse,
            sent: sent.clone(),
        })
    }

    /// Collects a chunk per snapshot on `board` (each new version in sync
    /// mode, the newest there is in async mode) and hands it to `send`
    /// until the board closes, `stop` is set or `send` says the receiver is
    /// gone. Returns the worker to keep.
    fn run(
        self,
        board: &SnapshotBoard,
        stop: &AtomicBool,
        send: &mut dyn FnMut(&TrajectoryChunk) -> Result<bool, ActorError>,
    ) -> Result<Kept, ActorError> {
        let sync = self.config.run.mode == SyncMode::Sync;
        let mut worker = self.reuse;
        let mut seen = None;
        while let Some(snapshot) = board.next(seen, sync, stop) {
            seen = Some(snapshot.version);
            let w = match worker.as_mut() {
                Some(w) => {
                    w.set_policy(&snapshot)?;
                    w
                }
                None => {
                    worker.insert(RolloutWorker::new(&self.config, self.id, self.num_envs, self.generation, &snapshot)?)
                }
            };
            let chunk = w.collect()?;
            if !send(&chunk)? {
                break;
            }
            self.sent.chunks.fetch_add(1, Ordering::Relaxed);
            self.sent.env_steps.fetch_add(chunk.steps() as u64, Ordering::Relaxed);
        }
        Ok(worker.map(|w| (self.toml, self.id, w)))
    }
}

/// One session: registration, then the data plane until it ends. Sets
/// `registered` once the learner has accepted the registration.
fn session(
    runtime: &tokio::runtime::Runtime,
    options: &RemoteOptions,
    worker: &mut Kept,
    stop: &Arc<AtomicBool>,
    registered: &mut bool,
) -> Result<SessionEnd, ActorError> {
    let (client, assignment) = runtime.block_on(async {
        let mut client = connect(&options.learner, options.auth_token.as_deref(), &options.tls).await?;
        let hello = v1::ActorHello {
            host: options.host.clone(),
            transport: match options.plane {
                Plane::Grpc => v1::Transport::Grpc,
                Plane::Shm => v1::Transport::Shm,
            } as i32,
            num_envs: options.num_envs.unwrap_or(0) as u32,
            requested_id: options.requested_id.or(worker.as_ref().map(|w| w.1)),
            host_key: eeac_shm::host_key().unwrap_or_default(),
        };
        let assignment = client.register(hello).await?.into_inner();
        Ok::<_, ActorError>((client, assignment))
    })?;
    *registered = true;
    tracing::info!("registered as actor {} of run {}", assignment.actor_id, assignment.run_id);
    match options.plane {
        Plane::Grpc => runtime.block_on(grpc_session(client, &assignment, worker, stop, &options.sent)),
        Plane::Shm => shm_session(&assignment, worker, stop, &options.sent),
    }
}

/// The shm data plane: parameters from the learner's service onto the
/// board on this thread, chunks out from the rollout thread.
fn shm_session(
    assignment: &v1::Assignment,
    worker: &mut Kept,
    stop: &Arc<AtomicBool>,
    sent: &Arc<SentCounters>,
) -> Result<SessionEnd, ActorError> {
    let names = assignment
        .shm
        .as_ref()
        .map(|s| eeac_shm::ServiceNames { trajectories: s.trajectories.clone(), parameters: s.parameters.clone() })
        .ok_or_else(|| ActorError::Invalid("the learner named no shared-memory services".into()))?;
    let rollout = Rollout::new(assignment, worker, sent)?;
    let steps = rollout.config.ppo.num_steps;
    // Room for one truncation and one finished episode per environment.
    let obs_dim = rollout.config.obs.dim();
    let words = eeac_shm::layout::payload_words(obs_dim, rollout.num_envs, steps, rollout.num_envs, rollout.num_envs)
        .ok_or_else(|| ActorError::Invalid("the chunk size overflows".into()))?;
    let plane = Arc::new(eeac_shm::ActorPlane::open(&names, rollout.id, words).map_err(ActorError::ShmOpen)?);
    let board = Arc::new(SnapshotBoard::default());
    let thread = {
        let (plane, board, stop) = (plane.clone(), board.clone(), stop.clone());
        std::thread::Builder::new()
            .name("eeac-rollout".into())
            .spawn(move || {
                let mut scratch = Vec::new();
                rollout.run(&board, &stop, &mut |chunk| {
                    plane.send(chunk, &mut scratch)?;
                    Ok(true)
                })
            })
            .map_err(|e| ActorError::Invalid(format!("cannot start the rollout thread: {e}")))?
    };
    let mut checked = Instant::now();
    // Consecutive listings that showed the learner gone: one could be a
    // listing taken while its node was being replaced.
    let mut misses = 0;
    let outcome = loop {
        if stop.load(Ordering::SeqCst) {
            break Ok(SessionEnd::Stopped);
        }
        if thread.is_finished() {
            // The rollout failed (its error is returned below).
            break Ok(SessionEnd::Stopped);
        }
        match plane.next_params(Duration::from_millis(200)) {
            Ok(Some(eeac_shm::Params::Version(s))) => board.publish(s),
            Ok(Some(eeac_shm::Params::Finished)) => break Ok(SessionEnd::Finished),
            Ok(None) => {}
            Err(e) => break Err(ActorError::Shm(e)),
        }
        if checked.elapsed() >= LIVENESS_EVERY {
            checked = Instant::now();
            misses = match plane.learner_alive() {
                eeac_shm::Liveness::Alive => 0,
                eeac_shm::Liveness::Gone => misses + 1,
                // Proves nothing either way.
                eeac_shm::Liveness::Unknown => misses,
            };
            if misses >= 2 {
                // A learner that finished and left may have sent its last
                // message since the previous check.
                if let Ok(Some(eeac_shm::Params::Finished)) = plane.next_params(Duration::ZERO) {
                    break Ok(SessionEnd::Finished);
                }
                break Err(ActorError::LearnerGone);
            }
        }
    };
    board.close();
    let kept = thread.join().map_err(|_| ActorError::Invalid("the rollout thread panicked".into()))?;
    *worker = kept?;
    outcome
}

/// The gRPC data plane.
async fn grpc_session(
    mut client: eeac_proto::client::Client,
    assignment: &v1::Assignment,
    worker: &mut Kept,
    stop: &Arc<AtomicBool>,
    sent: &Arc<SentCounters>,
) -> Result<SessionEnd, ActorError> {
    let id = assignment.actor_id;
    let rollout = Rollout::new(assignment, worker, sent)?;
    let mut watch = client.watch_parameters(v1::WatchRequest { actor_id: id }).await?.into_inner();
    let slot = Arc::new(SnapshotBoard::default());
    let (tx, rx) = tokio::sync::mpsc::channel::<v1::TrajectoryChunk>(2);
    let mut push_client = client.clone();
    let push =
        tokio::spawn(
            async move { push_client.push_trajectories(tokio_stream::wrappers::ReceiverStream::new(rx)).await },
        );
    let rollout = {
        let (slot, stop) = (slot.clone(), stop.clone());
        tokio::task::spawn_blocking(move || {
            rollout.run(&slot, &stop, &mut |chunk| Ok(tx.blocking_send(v1::TrajectoryChunk::from(chunk)).is_ok()))
        })
    };

    // Parameters in; the stream ends cleanly when training is over.
    let mut outcome = Ok(SessionEnd::Finished);
    loop {
        tokio::select! {
            message = watch.message() => match message {
                Ok(Some(p)) => match PolicySnapshot::try_from(&p) {
                    Ok(s) => slot.publish(s),
                    Err(e) => { outcome = Err(ActorError::Invalid(format!("bad parameters from the learner: {e}"))); break; }
                },
                Ok(None) => break,
                Err(e) => { outcome = Err(ActorError::Rpc(e)); break; }
            },
            _ = tokio::time::sleep(Duration::from_millis(200)) => {
                if stop.load(Ordering::SeqCst) { outcome = Ok(SessionEnd::Stopped); break; }
            }
        }
    }
    slot.close();
    let kept = rollout.await.map_err(|e| ActorError::Invalid(format!("rollout thread: {e}")))?;
    match kept {
        Ok(w) => *worker = w,
        Err(e) => return Err(e),
    }
    // The push stream ends once the rollout thread has dropped its sender.
    match push.await {
        Ok(Err(status)) if outcome.is_ok() && status.code() != tonic::Code::Unavailable => return Err(status.into()),
        _ => {}
    }
    outcome
}
