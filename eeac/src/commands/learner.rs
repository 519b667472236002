//! `eeac learner`: serve a training run, the learner alone, for a cluster:
//! its flags, and the run served from start to end by
//! [`eeac_learner::service::serve`].

use std::time::Duration;

use anyhow::Result;
use clap::Args;
use eeac_learner::Learner;
use eeac_learner::service::{ServeLimits, ServerTls, ServiceOptions, serve};

use crate::options::{RunArgs, ServerTlsArgs};
use crate::run::{Cadence, create_run_dir, prepare, stop_on_interrupt};

/// `eeac learner` flags.
#[derive(Debug, Args)]
pub struct LearnerArgs {
    /// The run.
    #[command(flatten)]
    pub run: RunArgs,
    /// Address to serve on (`127.0.0.1:0`: any free port; the bound address
    /// is printed as `listening on ADDR`).
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub listen: std::net::SocketAddr,
    /// Token every RPC must carry (`authorization: Bearer <token>`).
    #[arg(long, env = "EEAC_AUTH_TOKEN", hide_env_values = true)]
    pub auth_token: Option<String>,
    /// TLS.
    #[command(flatten)]
    pub tls: ServerTlsArgs,
    /// Also serve only the gRPC health service, in plaintext and without a
    /// token, on this address: for probes that speak neither TLS nor tokens
    /// (Kubernetes' native gRPC probes). It reveals nothing but "serving".
    #[arg(long, value_name = "ADDR")]
    pub health_listen: Option<std::net::SocketAddr>,
    /// Serve Prometheus metrics (steps, updates, actors, lag, refusals,
    /// checkpoint age, update durations) as plain HTTP at
    /// `http://ADDR/metrics`; off unless given.
    #[arg(long, value_name = "ADDR")]
    pub metrics_listen: Option<std::net::SocketAddr>,
    /// Do not offer the shared-memory data plane (shm actors are refused).
    #[arg(long, env = "EEAC_NO_SHM", value_parser = clap::builder::FalseyValueParser::new())]
    pub no_shm: bool,
    /// After training, keep answering status, checkpoint downloads and
    /// checkpoint watches for this many seconds (new actors are refused).
    #[arg(long, value_name = "S", default_value_t = 0.0, value_parser = seconds)]
    pub linger_s: f64,
    /// After training, wait while checkpoint followers (`eeac eval
    /// --follow`) are still connected, for at most this many seconds.
    #[arg(long, value_name = "S", default_value_t = 60.0, value_parser = seconds)]
    pub follower_wait_s: f64,
    /// Bounds on what clients may hold of the learner's ports.
    #[command(flatten)]
    pub limits: ServeLimitsArgs,
}

/// Bounds on connections and idle peers of `eeac learner` (its service and
/// health ports); see docs/guide/distributed.md, "Serving under load".
#[derive(Debug, Args)]
pub struct ServeLimitsArgs {
    /// Most TCP connections open at once per port; more are closed at once
    /// (lowered to fit the open-file limit, less 256 kept for files).
    #[arg(long, value_name = "N", default_value_t = ServeLimits::default().max_connections, value_parser = connections)]
    pub max_connections: usize,
    /// Most concurrent calls (HTTP/2 streams) on one connection; a client
    /// over it waits for one of its calls to end.
    #[arg(long, value_name = "N", default_value_t = ServeLimits::default().max_streams_per_connection, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub max_streams_per_connection: u32,
    /// A connection that sends nothing for this many seconds after it was
    /// accepted is closed.
    #[arg(long, value_name = "S", default_value_t = ServeLimits::default().handshake_timeout.as_secs_f64(), value_parser = positive_seconds)]
    pub handshake_timeout_s: f64,
    /// Seconds between the learner's HTTP/2 pings on each connection.
    #[arg(long, value_name = "S", default_value_t = ServeLimits::default().http2_keepalive_interval.as_secs_f64(), value_parser = positive_seconds)]
    pub keepalive_s: f64,
    /// A ping not answered within this many seconds closes the connection
    /// (a vanished peer, a stopped process).
    #[arg(long, value_name = "S", default_value_t = ServeLimits::default().http2_keepalive_timeout.as_secs_f64(), value_parser = positive_seconds)]
    pub keepalive_timeout_s: f64,
}

/// A connection count: 1 to a million.
fn connections(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n @ 1..=1_000_000) => Ok(n),
        _ => Err(format!("`{text}` is not a count of connections from 1 to 1000000")),
    }
}

/// A duration flag that must be more than 0 (at most a day).
fn positive_seconds(text: &str) -> Result<f64, String> {
    let s = seconds(text)?;
    if s <= 0.0 {
        return Err(format!("{s} s must be more than 0"));
    }
    Ok(s)
}

/// A duration flag: a finite number of seconds, at least 0 and at most a
/// day.
fn seconds(text: &str) -> Result<f64, String> {
    let s: f64 = text.trim().parse().map_err(|_| format!("`{text}` is not a number of seconds"))?;
    if !(0.0..=86_400.0).contains(&s) {
        return Err(format!("{s} s is outside 0..=86400"));
    }
    Ok(s)
}

/// Runs `eeac learner`.
pub fn exec(args: LearnerArgs) -> Result<()> {
    let (config, out, resumed) = prepare(&args.run)?;
    let run_id = create_run_dir(&config, &out)?;
    let stop = stop_on_interrupt("finishing this update and writing a final checkpoint")?;
    let mut learner = resumed.unwrap_or_else(|| Learner::new(&config));
    let options = ServiceOptions {
        listen: args.listen,
        out: out.clone(),
        run_id: run_id.clone(),
        auth_token: args.auth_token,
        shm: !args.no_shm,
        health_listen: args.health_listen,
        metrics_listen: args.metrics_listen,
        tls: args.tls.tls_cert.clone().zip(args.tls.tls_key.clone()).map(|(cert, key)| ServerTls {
            cert,
            key,
            client_ca: args.tls.tls_ca.clone(),
        }),
        linger: Duration::from_secs_f64(args.linger_s),
        follower_wait: Duration::from_secs_f64(args.follower_wait_s),
        limits: ServeLimits {
            max_connections: args.limits.max_connections,
            max_streams_per_connection: args.limits.max_streams_per_connection,
            handshake_timeout: Duration::from_secs_f64(args.limits.handshake_timeout_s),
            http2_keepalive_interval: Duration::from_secs_f64(args.limits.keepalive_s),
            http2_keepalive_timeout: Duration::from_secs_f64(args.limits.keepalive_timeout_s),
            ..ServeLimits::default()
        },
    };
    if options.tls.is_none() && !options.listen.ip().is_loopback() {
        tracing::warn!(
            "serving plaintext gRPC on {}: anyone on the network can read the traffic; \
             give --tls-cert and --tls-key (and --tls-ca for mutual TLS) outside a trusted network",
            options.listen
        );
    }
    let quiet = args.run.quiet;
    let mut cadence = Cadence::new();
    let outcome = serve(
        &mut learner,
        &options,
        &stop,
        &mut |addr| {
            // The first line of stdout: launchers read the port from it.
            println!("listening on {addr}");
            if !quiet {
                eprintln!("learner for {run_id} listening on {addr}; waiting for {} actors", config.run.actors);
            }
        },
        &mut |r| {
            if !quiet && cadence.due() {
                eprintln!(
                    "step {:>10} / {}  {:>7.0} steps/s  version {}",
                    r.stats.global_step, config.run.total_steps, r.steps_per_s, r.stats.policy_version
                );
            }
        },
    );
    let (summary, final_path) = outcome?;
    if !quiet {
        eprintln!(
            "trained {} steps in {:.1} s ({:.0} steps/s); final checkpoint {}",
            summary.steps,
            summary.seconds,
            summary.steps as f64 / summary.seconds.max(1e-9),
            final_path.display()
        );
    }
    Ok(())
}
