//! The gRPC data plane: chunk streams in (`PushTrajectories`, each chunk
//! admitted, then queued for the training loop) and parameter streams out
//! (`WatchParameters`, latest version wins, the actor disconnected when its
//! stream goes).

use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Instant;

use eeac_proto::v1;
use tokio_stream::{Stream, StreamExt};
use tonic::{Status, Streaming};

use super::{BoxStream, Published, Shared};
use crate::driver::Inbound;

impl Shared {
    /// `PushTrajectories`: admits each chunk of `stream` and queues it for
    /// the training loop; the first refusal ends the stream.
    pub(super) async fn push_trajectories(
        &self,
        mut stream: Streaming<v1::TrajectoryChunk>,
    ) -> std::result::Result<v1::PushSummary, Status> {
        let mut summary = v1::PushSummary::default();
        while let Some(message) = stream.next().await {
            let message = message.map_err(|e| {
                if e.code() == tonic::Code::OutOfRange || e.code() == tonic::Code::ResourceExhausted {
                    self.reject("oversized", format!("message too large: {}", e.message()))
                } else {
                    e
                }
            })?;
            let chunk = self.admit(message)?;
            let steps = chunk.steps() as u64;
            let tx = self.inbound.clone();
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
        Ok(summary)
    }
}

/// `WatchParameters`: the current version, then each one published after
/// it (latest wins), to `actor` until training is over.
pub(super) fn watch_parameters(shared: &Arc<Shared>, actor: u32) -> Tracked {
    let registered = shared.state().actors.get(&actor).map(|a| a.registered);
    let rx = shared.params.subscribe();
    let inner = tokio_stream::wrappers::WatchStream::new(rx)
        .take_while(|p| !matches!(p, Published::Finished))
        .filter_map(|p| match p {
            Published::Version(v) => Some(Ok((*v).clone())),
            _ => None,
        });
    Tracked { inner: Box::pin(inner), shared: shared.clone(), actor, registered }
}

/// A parameter stream that marks its actor disconnected when dropped (the
/// client went away).
pub(super) struct Tracked {
    inner: BoxStream<v1::PolicyParameters>,
    shared: Arc<Shared>,
    actor: u32,
    /// When the registration this stream belongs to was made: a stream of
    /// an earlier session that closes late must not disconnect the actor's
    /// new registration.
    registered: Option<Instant>,
}

impl Stream for Tracked {
    type Item = std::result::Result<v1::PolicyParameters, Status>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        self.inner.as_mut().poll_next(cx)
    }
}

impl Drop for Tracked {
    fn drop(&mut self) {
        if let Some(a) = self.shared.state().actors.get_mut(&self.actor)
            && Some(a.registered) == self.registered
        {
            a.connected = false;
        }
    }
}
