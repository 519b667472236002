//! An actor process talking to a learner over gRPC (`eeac actor`).
//!
//! A session registers (receiving the run's configuration and the actor's
//! id), subscribes to parameter versions, and streams chunks on one
//! `PushTrajectories` call. Rollouts run on a plain thread; the tokio
//! runtime only moves messages. When anything breaks (learner restarted,
//! network gone) the session ends and a new one starts after a backoff that
//! doubles from 0.2 s to 5 s; the rollout worker (environments and their
//! random streams) survives across sessions of the same run, so at most the
//! unsent chunk is lost. When the learner finishes, its parameter stream ends
//! cleanly and the actor exits 0.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use eeac_common::Config;
use eeac_common::rollout::PolicySnapshot;
use eeac_common::train::SyncMode;
use eeac_proto::client::connect;
use eeac_proto::v1;

use crate::{RolloutWorker, SnapshotBoard};

/// What can end an actor.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The learner refused or failed a call.
    #[error("learner: {0}")]
    Rpc(#[from] tonic::Status),
    /// The connection could not be made.
    #[error(transparent)]
    Connect(#[from] eeac_proto::client::ConnectError),
    /// The run's configuration or a parameter message is unusable.
    #[error("{0}")]
    Invalid(String),
    /// The simulator or policy refused its input.
    #[error(transparent)]
    Common(#[from] eeac_common::Error),
}

/// Where the learner is and how this actor presents itself.
#[derive(Clone, Debug)]
pub struct RemoteOptions {
    /// Learner URL, `http://host:port`.
    pub learner: String,
    /// Environments to step (`None`: the run's `run.envs_per_actor`).
    pub num_envs: Option<usize>,
    /// Actor id to ask for.
    pub requested_id: Option<u32>,
    /// This host's name, for status.
    pub host: String,
    /// Token for `authorization: Bearer <token>`.
    pub auth_token: Option<String>,
}

/// How a session ended.
enum SessionEnd {
    /// The learner finished training.
    Finished,
    /// Stopped by the caller.
    Stopped,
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
        match runtime.block_on(session(options, &mut worker, &stop)) {
            Ok(SessionEnd::Finished) | Ok(SessionEnd::Stopped) => return Ok(()),
            Err(ActorError::Rpc(s))
                if matches!(
                    s.code(),
                    tonic::Code::InvalidArgument | tonic::Code::Unauthenticated | tonic::Code::FailedPrecondition
                ) =>
            {
                // The learner refused us: retrying would be refused again.
                return Err(ActorError::Rpc(s));
            }
            Err(e) => {
                tracing::warn!("session ended: {e}; reconnecting in {:.1} s", backoff.as_secs_f64());
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        }
    }
}

async fn session(
    options: &RemoteOptions,
    worker: &mut Option<(String, u32, RolloutWorker)>,
    stop: &Arc<AtomicBool>,
) -> Result<SessionEnd, ActorError> {
    let mut client = connect(&options.learner, options.auth_token.as_deref()).await?;
    let hello = v1::ActorHello {
        host: options.host.clone(),
        transport: v1::Transport::Grpc as i32,
        num_envs: options.num_envs.unwrap_or(0) as u32,
        requested_id: options.requested_id.or(worker.as_ref().map(|w| w.1)),
    };
    let assignment = client.register(hello).await?.into_inner();
    let config = Config::from_toml_str(&assignment.config_toml)
        .map_err(|e| ActorError::Invalid(format!("the learner's configuration does not load: {e}")))?;
    let id = assignment.actor_id;
    tracing::info!("registered as actor {id} of run {}", assignment.run_id);
    let mut watch = client.watch_parameters(v1::WatchRequest { actor_id: id }).await?.into_inner();
    let slot = Arc::new(SnapshotBoard::default());
    let (tx, rx) = tokio::sync::mpsc::channel::<v1::TrajectoryChunk>(2);
    let mut push_client = client.clone();
    let push =
        tokio::spawn(
            async move { push_client.push_trajectories(tokio_stream::wrappers::ReceiverStream::new(rx)).await },
        );

    // The rollout thread: keeps the worker if the run and id are the same.
    let reuse = worker.take().filter(|(toml, wid, _)| *toml == assignment.config_toml && *wid == id);
    let num_envs = assignment.num_envs as usize;
    // A worker made now starts at the learner's current version.
    let generation = assignment.policy_version;
    let sync = config.run.mode == SyncMode::Sync;
    let rollout = {
        let (slot, stop) = (slot.clone(), stop.clone());
        let toml = assignment.config_toml.clone();
        tokio::task::spawn_blocking(move || -> Result<Option<(String, u32, RolloutWorker)>, ActorError> {
            let mut worker = reuse.map(|w| w.2);
            let mut seen = None;
            while let Some(snapshot) = slot.next(seen, sync, &stop) {
                seen = Some(snapshot.version);
                let w = match worker.as_mut() {
                    Some(w) => {
                        w.set_policy(&snapshot)?;
                        w
                    }
                    None => worker.insert(RolloutWorker::new(&config, id, num_envs, generation, &snapshot)?),
                };
                let chunk = w.collect()?;
                if tx.blocking_send(v1::TrajectoryChunk::from(&chunk)).is_err() {
                    break;
                }
            }
            Ok(worker.map(|w| (toml, id, w)))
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
