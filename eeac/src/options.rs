//! The flag groups several commands share: the configuration file, the
//! flags that define a training run, TLS for clients and for the learner,
//! and the small value types (`on`/`off`, suites, controllers). Each
//! command's own flags live with the command, in `commands/`.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, ValueEnum};
use eeac_common::Config;

/// Which controller a command runs, parsed from `--controller`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ControllerKind {
    /// The PID baseline with the configured (or `--pid`) gains.
    Pid,
    /// The same duty on every motor, always (the do-nothing reference).
    Constant,
    /// The newest valid checkpoint of `--run`.
    Latest,
    /// A checkpoint file.
    Checkpoint(PathBuf),
}

impl std::str::FromStr for ControllerKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "pid" => ControllerKind::Pid,
            "constant" => ControllerKind::Constant,
            "latest" => ControllerKind::Latest,
            path if path.ends_with(".safetensors") => ControllerKind::Checkpoint(PathBuf::from(path)),
            other => {
                return Err(format!(
                    "`{other}` is not a controller: use pid, constant, latest (with --run) or a .safetensors checkpoint"
                ));
            }
        })
    }
}

/// Target suites (`common::task` documents them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SuiteArg {
    /// One random target per 1 s episode.
    Ep,
    /// 5 s episodes whose targets change at 0.75 s and 3.75 s.
    Step,
    /// 8 s episodes whose targets change at 1.3 s, 4.1 s and 6.2 s.
    Hold,
    /// 5 s episodes, targets changing after random holds, random starts.
    Cont,
}

impl SuiteArg {
    /// The suite this flag names.
    pub fn suite(self) -> eeac_common::task::Suite {
        use eeac_common::task::Suite;
        match self {
            SuiteArg::Ep => Suite::Ep,
            SuiteArg::Step => Suite::Step,
            SuiteArg::Hold => Suite::Hold,
            SuiteArg::Cont => Suite::Cont,
        }
    }
}

/// On or off.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Switch {
    /// Enabled.
    On,
    /// Disabled.
    Off,
}

impl Switch {
    /// Whether it is on.
    pub fn is_on(self) -> bool {
        self == Switch::On
    }
}

/// Flags shared by every command that builds a configuration.
#[derive(Debug, Args)]
pub struct ConfigArgs {
    /// TOML configuration file; keys left out take the defaults of
    /// configs/default.toml (which is embedded in the binary).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

impl ConfigArgs {
    /// The `--config` file, read and validated, or the embedded defaults.
    pub fn load(&self) -> Result<Config> {
        crate::config::load_or_default(self.config.as_deref())
    }

    /// The `--config` file, read and validated, if one was given.
    pub fn load_given(&self) -> Result<Option<Config>> {
        self.config.as_deref().map(crate::config::load).transpose()
    }
}

/// Flags that define a training run. Each run flag overrides its
/// configuration key.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Configuration file (replaces the preset).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Shipped preset (`configs/<name>.toml`): `eeac` (the best controller found with the
    /// paper's method), `paper` (the paper as literally as it runs), `gymfc-ppo`, or `best`
    /// (the best controller found by any method: 100 M steps, not the paper's method).
    #[arg(long, default_value = "eeac")]
    pub preset: String,
    /// Environment steps to train (`run.total_steps`).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Run seed (`run.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Actors (`run.actors`): threads for inproc, processes for grpc; the
    /// learner waits for this many before its first update.
    #[arg(long)]
    pub actors: Option<usize>,
    /// Environments per actor (`run.envs_per_actor`).
    #[arg(long)]
    pub envs: Option<usize>,
    /// Run directory (default `runs/<preset>-s<seed>`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Continue the run in `--out` from its newest valid checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Continue the run in `--out` if it has a valid checkpoint, else start
    /// it: for workloads that restart a killed learner with the same flags
    /// (a Kubernetes Job, Compose's `restart`). The flags' configuration must
    /// be the run's own; only `--steps` may differ.
    #[arg(long, conflicts_with = "resume")]
    pub resume_if_any: bool,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

/// TLS flags of the learner: its certificate, and the CA of the clients it
/// requires (mutual TLS). Without them the learner serves plaintext.
#[derive(Debug, Args)]
pub struct ServerTlsArgs {
    /// The learner's certificate chain (PEM): serve TLS. Its names must
    /// include the host name clients put in their `https://` URL.
    #[arg(long, value_name = "FILE.pem", env = "EEAC_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of `--tls-cert` (PEM).
    #[arg(long, value_name = "FILE.pem", env = "EEAC_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// CA certificate (PEM) that client certificates must chain to: mutual
    /// TLS, a client without such a certificate is refused.
    #[arg(long, value_name = "FILE.pem", env = "EEAC_TLS_CA", requires = "tls_cert")]
    pub tls_ca: Option<PathBuf>,
}

/// TLS flags of a client; they apply to `https://` learner URLs.
#[derive(Clone, Debug, Args)]
pub struct ClientTlsArgs {
    /// CA certificate (PEM) the learner's certificate must chain to
    /// (required for an `https://` URL).
    #[arg(long, value_name = "FILE.pem", env = "EEAC_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// This client's certificate (PEM), for a learner that requires mutual
    /// TLS.
    #[arg(long, value_name = "FILE.pem", env = "EEAC_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of `--tls-cert` (PEM).
    #[arg(long, value_name = "FILE.pem", env = "EEAC_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

impl ClientTlsArgs {
    /// The files as the client library takes them.
    pub fn files(&self) -> eeac_proto::client::ClientTls {
        eeac_proto::client::ClientTls {
            ca: self.tls_ca.clone(),
            cert: self.tls_cert.clone(),
            key: self.tls_key.clone(),
        }
    }
}
