//! Talking to a learner as a client: connecting (with the token and the
//! TLS files), naming a failed RPC with a hint when the learner closed the
//! connection, and downloading a checkpoint verified end to end. The
//! commands that ask a learner something (`status`, `health`,
//! `checkpoints`, `follow`) and the process launcher use it.

use anyhow::{Context, Result, bail};
use eeac_learner::service::sha256_hex;
use eeac_proto::v1;

/// A current-thread tokio runtime for a command's few RPCs.
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread().enable_all().build().context("cannot start the runtime")
}

/// Connects to the learner at `url` with `token` and the client TLS files.
pub async fn client(
    url: &str,
    token: Option<&str>,
    tls: &eeac_proto::client::ClientTls,
) -> Result<eeac_proto::client::Client> {
    Ok(eeac_proto::client::connect(url, token, tls).await?)
}

/// An RPC's failure, with a hint when the learner closed the connection
/// (see [`eeac_proto::client::closed_hint`]).
pub fn rpc(what: &'static str) -> impl FnOnce(tonic::Status) -> anyhow::Error {
    move |status| match eeac_proto::client::closed_hint(&status) {
        Some(hint) => anyhow::anyhow!("{what}: {}: {hint}", eeac_proto::client::status_detail(&status)),
        None => anyhow::Error::new(status).context(what),
    }
}

/// A checkpoint file downloaded with `GetCheckpoint` and verified.
pub struct Downloaded {
    /// Its step.
    pub step: u64,
    /// The file.
    pub bytes: Vec<u8>,
    /// Its SHA-256, hex, as the learner announced it and the bytes hash.
    pub sha256: String,
}

/// Downloads one checkpoint: the chunks in order, the size the learner
/// gave, the SHA-256 it gave, and the checkpoint's own digest; any misfit is
/// an error and nothing is returned.
pub async fn download(
    c: &mut eeac_proto::client::Client,
    which: v1::get_checkpoint_request::Which,
) -> Result<Downloaded> {
    let mut stream = c
        .get_checkpoint(v1::GetCheckpointRequest { which: Some(which) })
        .await
        .map_err(rpc("GetCheckpoint"))?
        .into_inner();
    let (mut bytes, mut sha, mut total, mut step) = (Vec::new(), String::new(), 0u64, 0u64);
    while let Some(chunk) = stream.message().await.map_err(rpc("GetCheckpoint stream"))? {
        if bytes.is_empty() {
            sha = chunk.sha256.clone();
            total = chunk.total_size;
            step = chunk.step;
        }
        if chunk.offset != bytes.len() as u64 {
            bail!("chunk at offset {} arrived when {} bytes were in", chunk.offset, bytes.len());
        }
        bytes.extend_from_slice(&chunk.data);
    }
    if bytes.len() as u64 != total {
        bail!("received {} of {total} bytes", bytes.len());
    }
    let actual = sha256_hex(&bytes);
    if actual != sha {
        bail!("SHA-256 mismatch: the learner said {sha}, the bytes hash to {actual}; nothing written");
    }
    eeac_common::checkpoint::Checkpoint::from_bytes(&bytes).context("the downloaded checkpoint does not verify")?;
    Ok(Downloaded { step, bytes, sha256: actual })
}
