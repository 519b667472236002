//! The network side of a follower: one subscription to the learner's
//! `WatchCheckpoints` after another, with a backoff between them; each
//! announced checkpoint downloaded, verified and handed to the evaluation
//! loop as a [`Note`].

use std::fs;
use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use eeac_common::checkpoint::{self, Checkpoint};
use eeac_learner::service::sha256_hex;
use eeac_learner::store;
use eeac_proto::client::ClientTls;
use eeac_proto::v1;

use super::{BACKOFF, Note};
use crate::client::{client, download};
use crate::run::Cadence;

/// The network side: subscribe after step `after`, download each announced
/// checkpoint into `cache` (skipping files already there with the announced
/// hash), and tell the evaluation loop; reconnect with backoff whenever the
/// learner goes away; return after the run's end.
#[allow(clippy::too_many_arguments)]
pub(super) fn network(
    url: &str,
    token: Option<&str>,
    tls: &ClientTls,
    after: u64,
    run_id: Option<String>,
    cache: &Path,
    tx: &mpsc::Sender<Note>,
    mut done: tokio::sync::oneshot::Receiver<()>,
) {
    let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            let _ = tx.send(Note::Fatal(format!("cannot start the network runtime: {e}")));
            return;
        }
    };
    runtime.block_on(async {
        let mut after = after;
        let mut run_id = run_id;
        let mut backoff = BACKOFF.0;
        let mut cadence = Cadence::new();
        let mut first_failure = true;
        loop {
            match follow_once(url, token, tls, &mut after, &mut run_id, cache, tx, &mut backoff, &mut done).await {
                Ok(()) => return,
                Err(Failure::Fatal(why)) => {
                    let _ = tx.send(Note::Fatal(why));
                    return;
                }
                Err(Failure::Lost(why)) => {
                    if first_failure || cadence.due() {
                        eprintln!("learner {url}: {why}; reconnecting (backoff up to {} s)", BACKOFF.1.as_secs());
                        first_failure = false;
                    }
                }
            }
            tokio::time::sleep(backoff).await;
            backoff = (backoff * 2).min(BACKOFF.1);
        }
    });
}

/// Why one subscription ended.
enum Failure {
    /// Try again later (the learner is away, the stream broke).
    Lost(String),
    /// Stop following.
    Fatal(String),
}

/// A gRPC status as a [`Failure`]: the caller's own mistakes are fatal,
/// the rest passes.
fn failure(status: &tonic::Status) -> Failure {
    use tonic::Code;
    let text = format!("{}: {}", status.code(), status.message());
    match status.code() {
        Code::Unauthenticated | Code::PermissionDenied | Code::Unimplemented | Code::InvalidArgument => {
            Failure::Fatal(format!("the learner refused to be followed: {text}"))
        }
        _ => Failure::Lost(text),
    }
}

/// One subscription: until the run's end and `done` (`Ok`), or a failure.
#[allow(clippy::too_many_arguments)]
async fn follow_once(
    url: &str,
    token: Option<&str>,
    tls: &ClientTls,
    after: &mut u64,
    run_id: &mut Option<String>,
    cache: &Path,
    tx: &mpsc::Sender<Note>,
    backoff: &mut Duration,
    done: &mut tokio::sync::oneshot::Receiver<()>,
) -> std::result::Result<(), Failure> {
    let mut c =
        client(url, token, tls).await.map_err(|e| match e.downcast_ref::<eeac_proto::client::ConnectError>() {
            Some(eeac_proto::client::ConnectError::Unreachable { .. }) | None => Failure::Lost(format!("{e:#}")),
            Some(_) => Failure::Fatal(format!("{e:#}")),
        })?;
    let mut stream = c
        .watch_checkpoints(v1::WatchCheckpointsRequest { after_step: *after })
        .await
        .map_err(|s| failure(&s))?
        .into_inner();
    loop {
        let event = match stream.message().await {
            Ok(Some(e)) => e,
            Ok(None) => return Err(Failure::Lost("the checkpoint stream ended before the run did".into())),
            Err(s) => return Err(failure(&s)),
        };
        // A live subscription: the next failure starts a fresh backoff.
        *backoff = BACKOFF.0;
        match run_id {
            Some(have) if *have != event.run_id => {
                return Err(Failure::Fatal(format!(
                    "this evaluation follows run `{have}`, but the learner serves run `{}`: use another --out",
                    event.run_id
                )));
            }
            Some(_) => {}
            None => {
                *run_id = Some(event.run_id.clone());
                let _ = tx.send(Note::Run(event.run_id.clone()));
            }
        }
        match event.event {
            Some(v1::checkpoint_event::Event::Checkpoint(info)) => {
                if info.step <= *after {
                    continue;
                }
                fetch(&mut c, &info, cache).await?;
                *after = info.step;
                if tx.send(Note::Ready(info.step)).is_err() {
                    return Ok(());
                }
            }
            Some(v1::checkpoint_event::Event::RunEnd(end)) => {
                let _ = tx.send(Note::End(end));
                // Keep the stream open until the evaluations are done.
                let _ = done.await;
                return Ok(());
            }
            None => return Err(Failure::Fatal("the learner sent an empty checkpoint event".into())),
        }
    }
}

/// Makes sure `cache` holds the announced checkpoint `info`: a file already
/// there with the announced SHA-256 is kept, otherwise it is downloaded,
/// checked against the announcement and written atomically.
async fn fetch(
    c: &mut eeac_proto::client::Client,
    info: &v1::CheckpointInfo,
    cache: &Path,
) -> std::result::Result<(), Failure> {
    let path = cache.join(checkpoint::file_name(info.step));
    if fs::read(&path).is_ok_and(|b| sha256_hex(&b) == info.sha256 && Checkpoint::from_bytes(&b).is_ok()) {
        return Ok(());
    }
    let got = download(c, v1::get_checkpoint_request::Which::Step(info.step)).await.map_err(|e| match e
        .downcast_ref::<tonic::Status>()
    {
        Some(s) => failure(s),
        None => Failure::Lost(format!("downloading step {}: {e:#}", info.step)),
    })?;
    if got.step != info.step || got.sha256 != info.sha256 {
        // The file changed since it was announced: its new announcement
        // follows on a new subscription.
        return Err(Failure::Lost(format!(
            "step {} was announced with SHA-256 {}, the download has step {} and {}",
            info.step, info.sha256, got.step, got.sha256
        )));
    }
    store::write_bytes_atomic(&path, &got.bytes).map_err(|e| Failure::Fatal(e.to_string()))?;
    Ok(())
}
