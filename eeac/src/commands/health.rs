//! `eeac health`: ask a learner's gRPC health service whether it is
//! serving (exit 0) or not (exit 1), as a container health check does.

use std::time::Duration;

use anyhow::{Result, bail};
use clap::Args;

use crate::client::{rpc, runtime};
use crate::options::ClientTlsArgs;

/// `eeac health` flags.
#[derive(Debug, Args)]
pub struct HealthArgs {
    /// Learner URL (its service port, or its `--health-listen` port).
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub learner: String,
    /// Service to ask about (empty: the server as a whole).
    #[arg(long, default_value = "")]
    pub service: String,
    /// Seconds to wait for an answer.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
    /// TLS (for the service port of a TLS learner).
    #[command(flatten)]
    pub tls: ClientTlsArgs,
}

/// Runs `eeac health`: exit 0 if the learner's health service says
/// `SERVING` for `--service`, an error (exit 1) otherwise.
pub fn exec(args: HealthArgs) -> Result<()> {
    use tonic_health::pb::health_check_response::ServingStatus;
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        bail!("--timeout-s must be a positive number of seconds, got {}", args.timeout_s);
    }
    let timeout = Duration::from_secs_f64(args.timeout_s);
    runtime()?.block_on(async {
        let ask = async {
            let channel = eeac_proto::client::channel(&args.learner, &args.tls.files()).await?;
            let mut c = tonic_health::pb::health_client::HealthClient::new(channel);
            let request = tonic_health::pb::HealthCheckRequest { service: args.service.clone() };
            anyhow::Ok(c.check(request).await.map_err(rpc("Health/Check"))?.into_inner())
        };
        let answer = tokio::time::timeout(timeout, ask)
            .await
            .map_err(|_| anyhow::anyhow!("no answer from {} within {:.1} s", args.learner, args.timeout_s))??;
        match ServingStatus::try_from(answer.status) {
            Ok(ServingStatus::Serving) => {
                println!("serving");
                Ok(())
            }
            Ok(other) => bail!("{} is {}", args.learner, other.as_str_name()),
            Err(_) => bail!("{} answered an unknown status {}", args.learner, answer.status),
        }
    })
}
