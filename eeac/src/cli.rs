//! Command-line flags, parsed by clap and validated into typed arguments.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use eeac_learner::service::ServeLimits;

/// Train and evaluate energy-efficient quadcopter attitude controllers.
#[derive(Debug, Parser)]
#[command(name = "eeac", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a controller on a target suite and print the metrics.
    #[command(after_help = "Examples:\n  \
        eeac eval --controller pid --suite ep --episodes 100 --seed 1\n  \
        eeac eval --controller pid --suite step --trace step.csv --plot step.png\n  \
        eeac eval --controller pid --pid gymfc --json\n  \
        eeac eval --controller constant --duty 0.5\n  \
        eeac eval --controller runs/eeac-s1/checkpoints/step-010000000.safetensors --suite step --plot step.png\n  \
        eeac eval --controller latest --run runs/eeac-s1 --actuator-noise off\n  \
        eeac eval --follow --learner http://127.0.0.1:50051 --out evals/eeac-s1 --episodes 20 --seed 0")]
    Eval(EvalArgs),
    /// Train a controller with PPO.
    #[command(after_help = "Examples:\n  \
        eeac train                                        # the eeac preset, 10 M steps, runs/eeac-s1\n  \
        eeac train --preset gymfc-ppo --steps 2000000 --seed 3 --out runs/gymfc\n  \
        eeac train --config my.toml --out runs/mine\n  \
        eeac train --out runs/mine --resume               # continue from the newest valid checkpoint\n  \
        eeac train --transport grpc --actors 2            # actor processes over loopback gRPC instead of shm\n  \
        eeac train --transport inproc                     # one process: actor threads and the learner\n  \
        eeac train --eval-follow                          # and an evaluator process: evals/eeac-s1/fig7.png grows")]
    Train(TrainArgs),
    /// Serve a training run: the learner alone, for a cluster.
    #[command(after_help = "Examples:\n  \
        eeac learner --listen 0.0.0.0:50051 --out runs/cluster --actors 8\n  \
        eeac learner --listen 0.0.0.0:50051 --out runs/cluster --no-shm   # gRPC actors only\n  \
        eeac learner --listen 0.0.0.0:50051 --out runs/cluster --tls-cert learner.pem --tls-key learner-key.pem --tls-ca ca.pem\n  \
        eeac learner --listen 0.0.0.0:50051 --out runs/cluster --health-listen 0.0.0.0:50052 --metrics-listen 0.0.0.0:9464")]
    Learner(LearnerArgs),
    /// One actor process: step environments for a learner.
    #[command(after_help = "Examples:\n  \
        eeac actor --learner http://learner:50051 --transport grpc --envs 16\n  \
        eeac actor --learner http://127.0.0.1:50051 --transport shm          # on the learner's host\n  \
        eeac actor --learner https://learner:50051 --tls-ca ca.pem --tls-cert actor.pem --tls-key actor-key.pem")]
    Actor(ActorArgs),
    /// Ask a learner's gRPC health service whether it is serving (exit 0)
    /// or not (exit 1): a container health check.
    #[command(after_help = "Examples:\n  \
        eeac health --learner http://127.0.0.1:50052\n  \
        eeac health --learner https://learner:50051 --tls-ca ca.pem")]
    Health(HealthArgs),
    /// Query a learner's status.
    #[command(
        after_help = "Examples:\n  eeac status --learner http://127.0.0.1:50051\n  eeac status --json\n  eeac status --watch"
    )]
    Status(StatusArgs),
    /// List or download a learner's checkpoints, or verify checkpoint files.
    #[command(subcommand)]
    Checkpoints(CheckpointsCommand),
    /// Evaluate the checkpoints of runs and sweeps against the PID, draw the
    /// paper's figures and rank everything on every metric.
    #[command(after_help = "Examples:\n  \
        eeac report --run runs/eeac-s1 --run runs/gymfc-ppo-s1 --out reports/paper --actuator-noise on\n  \
        eeac report --run runs/eeac-s1 --run sweeps/alpha --out reports/cmp   # a sweep: one ranked entry per point")]
    Report(ReportArgs),
    /// Train every point of a hyperparameter grid with several seeds,
    /// evaluate each run beside the PID on every suite, and tabulate and plot
    /// the results.
    #[command(after_help = "Examples:\n  \
        eeac sweep --grid grid.toml --seeds 3 --out sweeps/alpha            # run (or resume) the whole sweep\n  \
        eeac sweep --grid grid.toml --seeds 3 --out sweeps/alpha --point 4  # one point, e.g. one cluster job\n  \
        eeac sweep --out sweeps/alpha --collect                             # rebuild summary.md and the figure")]
    Sweep(SweepArgs),
    /// Measure the throughput of the simulator, the networks, the learner
    /// and end-to-end training.
    #[command(after_help = "Examples:\n  eeac bench\n  eeac bench --rounds 9 --json\n  \
        eeac bench --only follow/ --rounds 5 --figure docs/watching/bench.png")]
    Bench(BenchArgs),
    /// Export a trained policy to run outside eeac: an ONNX model or a C99
    /// header and source.
    #[command(after_help = "Examples:\n  \
        eeac export --controller latest --run runs/eeac-s1 --format onnx -o eeac.onnx\n  \
        eeac export --controller runs/eeac-s1/checkpoints/step-010000000.safetensors --format c -o fw/eeac_policy.c")]
    Export(ExportArgs),
    /// Retune the PID gains by coordinate search on the step suite.
    #[command(after_help = "Example:\n  eeac tune-pid --start gymfc --episodes 16 --seed 1")]
    TunePid(TuneArgs),
}

/// Which controller `eeac eval` runs, parsed from `--controller`.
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

/// Flags shared by every command that builds a configuration.
#[derive(Debug, Args)]
pub struct ConfigArgs {
    /// TOML configuration file; keys left out take the defaults of
    /// configs/default.toml (which is embedded in the binary).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// `eeac eval` flags.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Configuration.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Controller to run: `pid`, `constant`, `latest` (the newest valid
    /// checkpoint of `--run`) or a checkpoint file. A checkpoint is evaluated
    /// with its deterministic policy (the mean) in its own configuration,
    /// with `--suite` and `--actuator-noise` applied on top.
    #[arg(long, default_value = "pid")]
    pub controller: ControllerKind,
    /// Run directory for `--controller latest`.
    #[arg(long, value_name = "DIR")]
    pub run: Option<PathBuf>,
    /// PID gain preset (`iris`, `gymfc`) overriding the configuration's.
    #[arg(long, value_name = "PRESET")]
    pub pid: Option<String>,
    /// Duty of the constant controller, in [0, 1].
    #[arg(long, default_value_t = 0.5)]
    pub duty: f32,
    /// Target suite (default: the configuration's `task.suite`, `ep` unless
    /// changed).
    #[arg(long, value_enum)]
    pub suite: Option<SuiteArg>,
    /// Fly the default `[task]` (the suites as `configs/default.toml` defines
    /// them, as `eeac sweep` scores every point) instead of the
    /// configuration's: a run trained on other episodes (0.5 s `ep`, say) is
    /// then scored on the same episodes as every other.
    #[arg(long)]
    pub default_task: bool,
    /// Number of episodes.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub episodes: u32,
    /// Evaluation seed: the same seed gives every controller the same targets
    /// and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Actuator (OU) noise on or off (overrides `actuator_noise.enabled`).
    #[arg(long, value_enum)]
    pub actuator_noise: Option<Switch>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the first episode's per-step trace to this CSV file.
    #[arg(long, value_name = "FILE.csv")]
    pub trace: Option<PathBuf>,
    /// Plot the first episode's rates against the targets to this PNG file
    /// (an SVG is written beside it).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Follow a training run: evaluate every checkpoint the learner at
    /// `--learner` announces, as `eeac report` does, into `--out`, until the
    /// run has finished (see docs/guide/watching.md).
    #[arg(long, requires_all = ["learner", "out"],
          conflicts_with_all = ["controller", "run", "pid", "duty", "json", "trace", "plot"])]
    pub follow: bool,
    /// Learner URL to follow.
    #[arg(long, value_name = "URL", requires = "follow")]
    pub learner: Option<String>,
    /// Directory of a followed evaluation (`checkpoints.csv`, figures, the
    /// downloaded checkpoints); an existing one is resumed.
    #[arg(long, value_name = "DIR", requires = "follow")]
    pub out: Option<PathBuf>,
    /// Redraw the figures after every N evaluated checkpoints (and at the
    /// end).
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub plot_every: u64,
    /// Token for the learner (`authorization: Bearer <token>`).
    #[arg(long, env = "EEAC_AUTH_TOKEN", hide_env_values = true)]
    pub auth_token: Option<String>,
    /// TLS to the followed learner.
    #[command(flatten)]
    pub tls: ClientTlsArgs,
}

/// What `eeac export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ExportFormat {
    /// An ONNX model (opset 13): input `obs` [N, obs_dim], output `duty` [N, 4].
    Onnx,
    /// A C99 header and source: `eeac_policy(obs, duty)`, weights as constants.
    C,
}

/// `eeac export` flags.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The policy: a checkpoint file, or `latest` (the newest valid
    /// checkpoint of `--run`).
    #[arg(long)]
    pub controller: ControllerKind,
    /// Run directory for `--controller latest`.
    #[arg(long, value_name = "DIR")]
    pub run: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// Output file: the `.onnx` model, or for C the `.c` source (the header
    /// is written beside it with the same name and `.h`).
    #[arg(short = 'o', long = "out", value_name = "FILE")]
    pub out: PathBuf,
}

/// `eeac tune-pid` flags.
#[derive(Debug, Args)]
pub struct TuneArgs {
    /// Configuration (airframe, task timing; the suite is always `step`).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Gain preset to start from.
    #[arg(long, default_value = "gymfc")]
    pub start: String,
    /// Episodes per objective evaluation.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub episodes: u32,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rounds of the coordinate search over all nine gains.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub rounds: u32,
}

/// How trajectories reach the learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    /// A learner process and actor processes, over iceoryx2 shared memory.
    Shm,
    /// A learner process and actor processes, over gRPC on loopback.
    Grpc,
    /// Actor threads and the learner in this process, over channels.
    Inproc,
}

/// Flags that define a training run. Each run flag overrides its
/// configuration key.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Configuration file (replaces the preset).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Shipped preset (`configs/<name>.toml`): `eeac` (the best controller found with the
    /// paper's method), `paper` (the paper as literally as it runs) or `gymfc-ppo`.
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

/// `eeac train` flags.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The run.
    #[command(flatten)]
    pub run: RunArgs,
    /// Data plane between actors and learner: `shm` (a learner process and
    /// actor processes over shared memory), `grpc` (the same processes over
    /// loopback gRPC) or `inproc` (threads in this process). See
    /// docs/guide/distributed.md, "Transports: which to pick".
    #[arg(long, value_enum, default_value = "shm")]
    pub transport: Transport,
    /// Start an evaluator process beside the run (`eeac eval --follow`,
    /// 20 `ep` episodes of seed 0 per checkpoint, as `eeac report`): its
    /// lines show with the run's, its rows and figures go to `--eval-out`.
    /// Needs `--transport shm` or `grpc`.
    #[arg(long)]
    pub eval_follow: bool,
    /// Directory of that evaluation (default `evals/<run directory name>`).
    #[arg(long, value_name = "DIR", requires = "eval_follow")]
    pub eval_out: Option<PathBuf>,
}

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

/// Largest `--seeds` of `eeac sweep`: run seeds stay far below the sweep's
/// evaluation seed (`EVAL_SEED` in `sweep`). It lives here, with the flag it
/// bounds, so that `cli` imports no command module.
pub const MAX_SEEDS: u64 = 1000;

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

/// `eeac status` flags.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// Learner URL.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub learner: String,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Refresh every second until interrupted or the learner goes away.
    #[arg(long)]
    pub watch: bool,
    /// Token for the learner.
    #[arg(long, env = "EEAC_AUTH_TOKEN", hide_env_values = true)]
    pub auth_token: Option<String>,
    /// TLS.
    #[command(flatten)]
    pub tls: ClientTlsArgs,
}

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

/// `eeac report` flags.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Evaluation configuration (default: the first run's `config.toml`).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Run directory, or an `eeac sweep` output directory (one entry per
    /// point, averaged over its seeds); repeat for several.
    #[arg(long, value_name = "DIR", required = true)]
    pub run: Vec<PathBuf>,
    /// Output directory for figures, CSV and summary.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Episodes per checkpoint.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub episodes: u32,
    /// Evaluation seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Actuator noise in the evaluation environment.
    #[arg(long, value_enum)]
    pub actuator_noise: Option<Switch>,
    /// Evaluate every N-th checkpoint (the last one always).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
}

/// `eeac bench` flags.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Timed rounds per benchmark (the median is reported).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rounds: u32,
    /// Steps of each end-to-end training round.
    #[arg(long, default_value_t = 300_000)]
    pub train_steps: u64,
    /// Run only the benchmarks whose name contains this (repeatable), e.g.
    /// `--only shm/ --only train/`.
    #[arg(long, value_name = "TEXT")]
    pub only: Vec<String>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Draw the benchmarks measured in turns (`train/`, `follow/`), every
    /// round, to this PNG (and SVG) file.
    #[arg(long, value_name = "FILE.png")]
    pub figure: Option<PathBuf>,
}

/// How `eeac sweep` picks the checkpoint of a run to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Select {
    /// The newest valid checkpoint.
    Final,
    /// Of the last 10 checkpoints, the one with the lowest MAE on validation
    /// episodes of the run's own suite and actuator noise.
    Best,
}

impl Select {
    /// The name used on the command line and in `results.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Select::Final => "final",
            Select::Best => "best",
        }
    }
}

/// `eeac sweep` flags.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Grid file (TOML: `base`, `steps`, `[set]`, `[axes]`, `[[point]]`).
    #[arg(long, value_name = "FILE", required_unless_present = "collect")]
    pub grid: Option<PathBuf>,
    /// Seeds per point: runs with `run.seed` = 1..=N.
    #[arg(long, value_name = "N", required_unless_present = "collect",
          value_parser = clap::value_parser!(u64).range(1..=MAX_SEEDS))]
    pub seeds: Option<u64>,
    /// Output directory of the sweep (also where a sweep resumes from).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Runs trained or evaluated at once (default: the number of CPUs).
    #[arg(long, value_name = "N", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub jobs: Option<usize>,
    /// Episodes per evaluation (and per validation of `--select best`).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub episodes: u32,
    /// Which checkpoint of a run to evaluate.
    #[arg(long, value_enum, default_value = "final")]
    pub select: Select,
    /// Run only this point (all its seeds, or `--seed`) and append its rows,
    /// e.g. one point per cluster job; build the summary with `--collect`.
    #[arg(long, value_name = "INDEX")]
    pub point: Option<usize>,
    /// Run only this seed.
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Train nothing: only rebuild `summary.md` and the figure from
    /// `results.csv`.
    #[arg(long, conflicts_with_all = ["point", "seed", "seeds", "jobs"])]
    pub collect: bool,
    /// Print failures only.
    #[arg(long)]
    pub quiet: bool,
}
