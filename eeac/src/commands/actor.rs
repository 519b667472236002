//! `eeac actor`: one actor process that steps environments for a learner,
//! over gRPC or shared memory ([`eeac_actor::remote`]), with a progress
//! line now and then.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use clap::{Args, ValueEnum};
use eeac_actor::remote::{self, RemoteOptions, SentCounters};

use crate::options::ClientTlsArgs;
use crate::run::{Cadence, stop_on_interrupt};

/// `eeac actor` flags.
#[derive(Debug, Args)]
pub struct ActorArgs {
    /// Learner URL.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub learner: String,
    /// Data plane: `grpc` (any host) or `shm` (the learner's host only).
    #[arg(long, value_enum, default_value = "grpc")]
    pub transport: ActorTransport,
    /// Environments to step (default: the run's `run.envs_per_actor`).
    #[arg(long)]
    pub envs: Option<usize>,
    /// Actor id to ask for (default: the lowest free one).
    #[arg(long)]
    pub id: Option<u32>,
    /// Token for the learner (`authorization: Bearer <token>`).
    #[arg(long, env = "EEAC_AUTH_TOKEN", hide_env_values = true)]
    pub auth_token: Option<String>,
    /// TLS.
    #[command(flatten)]
    pub tls: ClientTlsArgs,
    /// No progress lines (the chunks and steps sent, every
    /// `EEAC_PROGRESS_INTERVAL_S`, default 10 s).
    #[arg(long)]
    pub quiet: bool,
}

/// Data planes an actor process can use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ActorTransport {
    /// Streaming RPCs (any host).
    Grpc,
    /// iceoryx2 shared memory (the learner's host only).
    Shm,
}

/// Runs `eeac actor`. Unless `--quiet`, a line per
/// [`crate::run::progress_interval`] says how many chunks and steps the
/// actor has sent, so its log shows it working.
pub fn exec(args: ActorArgs) -> Result<()> {
    let stop = stop_on_interrupt("stopping after this chunk")?;
    let host =
        std::fs::read_to_string("/etc/hostname").map(|h| h.trim().to_owned()).unwrap_or_else(|_| "unknown".into());
    let sent = Arc::new(SentCounters::default());
    let options = RemoteOptions {
        learner: args.learner,
        tls: args.tls.files(),
        num_envs: args.envs,
        requested_id: args.id,
        host,
        auth_token: args.auth_token,
        plane: match args.transport {
            ActorTransport::Grpc => remote::Plane::Grpc,
            ActorTransport::Shm => remote::Plane::Shm,
        },
        sent: sent.clone(),
    };
    let done = Arc::new(AtomicBool::new(false));
    let reporter = (!args.quiet).then(|| {
        let (sent, done) = (sent.clone(), done.clone());
        std::thread::spawn(move || {
            let mut cadence = Cadence::new();
            let started = Instant::now();
            while !done.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(100));
                if cadence.due() {
                    let steps = sent.env_steps.load(Ordering::Relaxed);
                    eprintln!(
                        "actor: {} chunks, {steps} env steps sent ({:.0} steps/s)",
                        sent.chunks.load(Ordering::Relaxed),
                        steps as f64 / started.elapsed().as_secs_f64().max(1e-9)
                    );
                }
            }
        })
    });
    let result = remote::run(&options, stop);
    done.store(true, Ordering::SeqCst);
    if let Some(r) = reporter {
        let _ = r.join();
    }
    result?;
    Ok(())
}
