//! `eeac checkpoints`: verify checkpoint files on disk, or list and
//! download a learner's checkpoints.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use eeac_learner::{Learner, store};
use eeac_proto::v1;

use crate::client::{client, download, rpc, runtime};
use crate::options::ClientTlsArgs;

/// `eeac checkpoints` subcommands.
#[derive(Debug, Subcommand)]
pub enum CheckpointsCommand {
    /// Verify checkpoint files on disk (format, metadata, SHA-256 digest,
    /// and that a learner can resume from each); a directory stands for
    /// every checkpoint in it. Fails when any does not verify or none is
    /// found.
    Verify {
        /// Checkpoint files or directories (a run's `checkpoints/`).
        #[arg(required = true, value_name = "PATH")]
        paths: Vec<PathBuf>,
    },
    /// List a learner's checkpoints.
    List {
        /// Learner URL.
        #[arg(long, default_value = "http://127.0.0.1:50051")]
        learner: String,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Token for the learner.
        #[arg(long, env = "EEAC_AUTH_TOKEN", hide_env_values = true)]
        auth_token: Option<String>,
        /// TLS.
        #[command(flatten)]
        tls: ClientTlsArgs,
    },
    /// Download a checkpoint, verified by SHA-256.
    Pull {
        /// Learner URL.
        #[arg(long, default_value = "http://127.0.0.1:50051")]
        learner: String,
        /// Step of the checkpoint, or `latest`.
        #[arg(long, default_value = "latest")]
        step: String,
        /// Where to write it.
        #[arg(short = 'o', long, value_name = "FILE")]
        output: PathBuf,
        /// Token for the learner.
        #[arg(long, env = "EEAC_AUTH_TOKEN", hide_env_values = true)]
        auth_token: Option<String>,
        /// TLS.
        #[command(flatten)]
        tls: ClientTlsArgs,
    },
}

/// `eeac checkpoints verify`: loads every file (a directory stands for its
/// checkpoints, leftover temporary files included, so a half-written one is
/// reported), prints one line per file and fails if any is bad.
fn verify_checkpoints(paths: &[PathBuf]) -> Result<()> {
    let mut files = Vec::new();
    for path in paths {
        if path.is_dir() {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
                .with_context(|| format!("cannot read {}", path.display()))?
                .map(|e| e.map(|e| e.path()))
                .collect::<std::io::Result<_>>()
                .with_context(|| format!("cannot read {}", path.display()))?;
            entries.retain(|p| p.is_file());
            entries.sort();
            files.extend(entries);
        } else {
            files.push(path.clone());
        }
    }
    if files.is_empty() {
        bail!(
            "no checkpoint files in {}",
            paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    let mut bad = 0usize;
    for file in &files {
        let verdict =
            store::load(file).and_then(|c| Learner::from_checkpoint(&c).map(|_| c.meta)).map_err(|e| e.to_string());
        match verdict {
            Ok(meta) => println!("ok   {}  step {} version {}", file.display(), meta.step, meta.policy_version),
            Err(e) => {
                bad += 1;
                println!("BAD  {}  {e}", file.display());
            }
        }
    }
    if bad > 0 {
        bail!("{bad} of {} checkpoint files do not verify", files.len());
    }
    Ok(())
}

/// Runs `eeac checkpoints`.
pub fn exec(cmd: CheckpointsCommand) -> Result<()> {
    runtime()?.block_on(async {
        match cmd {
            CheckpointsCommand::Verify { paths } => verify_checkpoints(&paths),
            CheckpointsCommand::List { learner, json, auth_token, tls } => {
                let mut c = client(&learner, auth_token.as_deref(), &tls.files()).await?;
                let list = c
                    .list_checkpoints(v1::ListCheckpointsRequest {})
                    .await
                    .map_err(rpc("ListCheckpoints"))?
                    .into_inner();
                if json {
                    let rows: Vec<_> = list
                        .checkpoints
                        .iter()
                        .map(|c| {
                            serde_json::json!({
                                "step": c.step,
                                "name": c.name,
                                "size_bytes": c.size_bytes,
                                "sha256": c.sha256,
                                "policy_version": c.policy_version,
                                "written_unix_s": c.written_unix_s,
                            })
                        })
                        .collect();
                    println!("{}", serde_json::to_string_pretty(&rows)?);
                } else {
                    for c in &list.checkpoints {
                        println!("{:>12}  {:<28} {:>8} B  {}", c.step, c.name, c.size_bytes, c.sha256);
                    }
                }
                Ok(())
            }
            CheckpointsCommand::Pull { learner, step, output, auth_token, tls } => {
                let which = if step == "latest" {
                    v1::get_checkpoint_request::Which::Latest(true)
                } else {
                    v1::get_checkpoint_request::Which::Step(
                        step.parse().with_context(|| format!("--step must be a number or `latest`, got `{step}`"))?,
                    )
                };
                let mut c = client(&learner, auth_token.as_deref(), &tls.files()).await?;
                let got = download(&mut c, which).await?;
                store::write_bytes_atomic(&output, &got.bytes)?;
                eprintln!(
                    "step {}: {} bytes, sha256 {}, written to {}",
                    got.step,
                    got.bytes.len(),
                    got.sha256,
                    output.display()
                );
                Ok(())
            }
        }
    })
}
