//! The distributed commands: `eeac learner`, `eeac actor`, `eeac status`,
//! `eeac checkpoints`, and `eeac train --transport shm|grpc`, which launches
//! a learner process and actor processes of this same binary on this host.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use eeac_actor::remote::{self, RemoteOptions, SentCounters};
use eeac_learner::service::{ServeLimits, ServerTls, ServiceOptions, serve, sha256_hex};
use eeac_learner::{Learner, store};
use eeac_proto::v1;
use serde::Serialize;

use crate::cli::{ActorArgs, CheckpointsCommand, ClientTlsArgs, HealthArgs, LearnerArgs, RunArgs, StatusArgs};
use crate::run::{
    Cadence, Progress, create_run_dir, prepare, report_final, stop_flag, stop_on_interrupt, write_failures_note,
};
use crate::supervise::{self, Supervisor};

/// Runs `eeac learner`.
pub fn learner(args: LearnerArgs) -> Result<()> {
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

/// Runs `eeac actor`. Unless `--quiet`, a line per
/// [`crate::run::progress_interval`] says how many chunks and steps the
/// actor has sent, so its log shows it working.
pub fn actor(args: ActorArgs) -> Result<()> {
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
            crate::cli::ActorTransport::Grpc => remote::Plane::Grpc,
            crate::cli::ActorTransport::Shm => remote::Plane::Shm,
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

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread().enable_all().build().context("cannot start the runtime")
}

/// Connects to the learner at `url` with `token` and the client TLS files.
pub async fn client(url: &str, token: Option<&str>, tls: &ClientTlsArgs) -> Result<eeac_proto::client::Client> {
    Ok(eeac_proto::client::connect(url, token, &tls.files()).await?)
}

/// An RPC's failure, with a hint when the learner closed the connection
/// (see [`eeac_proto::client::closed_hint`]).
fn rpc(what: &'static str) -> impl FnOnce(tonic::Status) -> anyhow::Error {
    move |status| match eeac_proto::client::closed_hint(&status) {
        Some(hint) => anyhow::anyhow!("{what}: {}: {hint}", eeac_proto::client::status_detail(&status)),
        None => anyhow::Error::new(status).context(what),
    }
}

/// `GetStatus` as JSON.
#[derive(Serialize)]
struct StatusJson {
    run_id: String,
    phase: String,
    mode: String,
    env_steps: u64,
    total_steps: u64,
    updates: u64,
    policy_version: u64,
    collected_steps_per_s: f64,
    trained_steps_per_s: f64,
    recent_episode_return: f64,
    recent_rate_error_rad_s: f64,
    latest_checkpoint_step: u64,
    uptime_s: f64,
    dropped_chunks: u64,
    lag: (u64, f64, u64),
    rejected: Vec<(String, u64)>,
    planned_actors: u32,
    started_with_actors: u32,
    /// Failed write attempts of the run's files: the longest current run
    /// of one file, all since the learner started, the newest message.
    write_failures_in_a_row: u32,
    write_failures_total: u64,
    last_write_error: String,
    actors: Vec<ActorJson>,
    /// The newest evaluation a follower reported.
    latest_evaluation: Option<EvaluationJson>,
}

/// A follower's evaluation of one checkpoint.
#[derive(Serialize)]
struct EvaluationJson {
    step: u64,
    mae_rad_s: f64,
    energy_mech_j: f64,
    mean_motor_delta_rpm: f64,
    suite: String,
    episodes: u32,
}

/// One actor's row.
#[derive(Serialize)]
struct ActorJson {
    id: u32,
    host: String,
    transport: String,
    steps: u64,
    lag: u64,
    last_seen_s_ago: f64,
    connected: bool,
    /// Missed a sync update's straggler deadline; not waited for until it
    /// sends again.
    left_out: bool,
}

fn status_json(s: v1::Status) -> StatusJson {
    StatusJson {
        run_id: s.run_id,
        phase: s.phase,
        mode: s.mode,
        env_steps: s.env_steps,
        total_steps: s.total_steps,
        updates: s.updates,
        policy_version: s.policy_version,
        collected_steps_per_s: s.collected_steps_per_s,
        trained_steps_per_s: s.trained_steps_per_s,
        recent_episode_return: s.recent_episode_return,
        recent_rate_error_rad_s: s.recent_rate_error_rad_s,
        latest_checkpoint_step: s.latest_checkpoint_step,
        uptime_s: s.uptime_s,
        dropped_chunks: s.dropped_chunks,
        lag: (s.lag_min, s.lag_mean, s.lag_max),
        rejected: s.rejected.into_iter().map(|r| (r.reason, r.count)).collect(),
        latest_evaluation: s.latest_evaluation.map(|e| EvaluationJson {
            step: e.step,
            mae_rad_s: e.mae_rad_s,
            energy_mech_j: e.energy_mech_j,
            mean_motor_delta_rpm: e.mean_motor_delta_rpm,
            suite: e.suite,
            episodes: e.episodes,
        }),
        planned_actors: s.planned_actors,
        started_with_actors: s.started_with_actors,
        write_failures_in_a_row: s.write_failures_in_a_row,
        write_failures_total: s.write_failures_total,
        last_write_error: s.last_write_error,
        actors: s
            .actors
            .into_iter()
            .map(|a| ActorJson {
                id: a.id,
                host: a.host,
                transport: match v1::Transport::try_from(a.transport) {
                    Ok(v1::Transport::Shm) => "shm".into(),
                    _ => "grpc".into(),
                },
                steps: a.steps,
                lag: a.lag,
                last_seen_s_ago: a.last_seen_s_ago,
                connected: a.connected,
                left_out: a.left_out,
            })
            .collect(),
    }
}

fn print_status(s: &StatusJson) {
    println!(
        "run {}  phase {}  mode {}  steps {} / {}  updates {}  version {}",
        s.run_id, s.phase, s.mode, s.env_steps, s.total_steps, s.updates, s.policy_version
    );
    println!(
        "  collected {:.0} steps/s  trained {:.0} steps/s  return {:.2}  rate error {:.3} rad/s  checkpoint {}  up {:.0} s",
        s.collected_steps_per_s,
        s.trained_steps_per_s,
        s.recent_episode_return,
        s.recent_rate_error_rad_s,
        s.latest_checkpoint_step,
        s.uptime_s
    );
    println!(
        "  dropped {}  lag min/mean/max {}/{:.2}/{}  rejected {:?}",
        s.dropped_chunks, s.lag.0, s.lag.1, s.lag.2, s.rejected
    );
    if let Some(e) = &s.latest_evaluation {
        println!(
            "  evaluated step {}: MAE {:.4} rad/s  motor change {:.2} RPM/step  shaft energy {:.2} J  ({} {} episodes)",
            e.step, e.mae_rad_s, e.mean_motor_delta_rpm, e.energy_mech_j, e.episodes, e.suite
        );
    }
    if s.write_failures_total > 0 {
        println!(
            "  write failures {} in a row, {} in all; last: {}",
            s.write_failures_in_a_row, s.write_failures_total, s.last_write_error
        );
    }
    let connected = s.actors.iter().filter(|a| a.connected).count();
    let short = if s.started_with_actors > 0 && s.started_with_actors < s.planned_actors {
        format!(
            "  (elastic start: began with {} of {}; a sync run is bit-reproducible only with all)",
            s.started_with_actors, s.planned_actors
        )
    } else {
        String::new()
    };
    println!("  actors {connected} connected of {} planned{short}", s.planned_actors);
    println!(
        "  {:>4}  {:<16} {:<9} {:>12} {:>5} {:>10}  connected  left out",
        "id", "host", "transport", "steps", "lag", "seen (s)"
    );
    for a in &s.actors {
        println!(
            "  {:>4}  {:<16} {:<9} {:>12} {:>5} {:>10.1}  {:<9}  {}",
            a.id, a.host, a.transport, a.steps, a.lag, a.last_seen_s_ago, a.connected, a.left_out
        );
    }
}

/// Runs `eeac status`.
pub fn status(args: StatusArgs) -> Result<()> {
    runtime()?.block_on(async {
        let mut c = client(&args.learner, args.auth_token.as_deref(), &args.tls).await?;
        loop {
            let s = status_json(c.get_status(v1::StatusRequest {}).await.map_err(rpc("GetStatus"))?.into_inner());
            if args.json {
                println!("{}", serde_json::to_string(&s)?);
            } else {
                print_status(&s);
            }
            if !args.watch {
                return Ok(());
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
    })
}

/// Runs `eeac health`: exit 0 if the learner's health service says
/// `SERVING` for `--service`, an error (exit 1) otherwise.
pub fn health(args: HealthArgs) -> Result<()> {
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
pub fn checkpoints(cmd: CheckpointsCommand) -> Result<()> {
    runtime()?.block_on(async {
        match cmd {
            CheckpointsCommand::Verify { paths } => verify_checkpoints(&paths),
            CheckpointsCommand::List { learner, json, auth_token, tls } => {
                let mut c = client(&learner, auth_token.as_deref(), &tls).await?;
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
                let mut c = client(&learner, auth_token.as_deref(), &tls).await?;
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

/// Removes the TLS environment variables from a child's environment.
fn plaintext_env(cmd: &mut Command) {
    for var in ["EEAC_TLS_CERT", "EEAC_TLS_KEY", "EEAC_TLS_CA"] {
        cmd.env_remove(var);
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

/// The `eeac eval --follow` process of `eeac train --eval-follow`, and its
/// standard error read line by line on a thread.
struct Evaluator {
    child: Child,
    /// Lines of its standard error, for the launcher to print above its bar.
    lines: std::sync::mpsc::Receiver<String>,
    reader: Option<std::thread::JoinHandle<()>>,
    /// `--quiet`: its lines are read and dropped.
    quiet: bool,
}

impl Evaluator {
    /// Prints the lines that have arrived.
    fn show(&self, progress: &Progress) {
        while let Ok(line) = self.lines.try_recv() {
            if !self.quiet {
                progress.println(&format!("eval: {line}"));
            }
        }
    }
}

/// Starts `eeac eval --follow` for the learner at `url` into `out`.
fn start_evaluator(exe: &std::path::Path, url: &str, out: &std::path::Path, quiet: bool) -> Result<Evaluator> {
    let mut cmd = Command::new(exe);
    cmd.args(["eval", "--follow", "--learner", url, "--out"]).arg(out);
    plaintext_env(&mut cmd);
    let mut child =
        cmd.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().context("cannot start the evaluator process")?;
    let stderr = child.stderr.take().context("the evaluator has no stderr")?;
    let (tx, lines) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Ok(Evaluator { child, lines, reader: Some(reader), quiet })
}

/// Sends SIGINT to a child (std has no signal API; `kill` is everywhere).
fn interrupt(child: &Child) {
    let _ = Command::new("kill").args(["-INT", &child.id().to_string()]).status();
}

/// `eeac train --transport shm|grpc`: one learner process and `run.actors`
/// actor processes of this binary on this host, whose data goes over shared
/// memory (`shm`) or loopback gRPC; one progress bar. With `follow`
/// (`--eval-follow`, and its `--eval-out` if given) an `eeac eval --follow`
/// process evaluates each checkpoint beside the run; its lines are shown
/// above the bar and the launcher waits for it to finish.
pub fn launch(args: RunArgs, shm: bool, follow: Option<Option<std::path::PathBuf>>) -> Result<()> {
    let (config, out, _) = prepare(&args)?;
    let exe = std::env::current_exe().context("cannot find the eeac binary")?;
    let mut learner_cmd = Command::new(&exe);
    // The processes meet over loopback plaintext: TLS settings exported for
    // other commands must not reach them.
    plaintext_env(&mut learner_cmd);
    learner_cmd.arg("learner").arg("--listen").arg("127.0.0.1:0").arg("--out").arg(&out).arg("--quiet");
    match &args.config.config {
        Some(path) => {
            learner_cmd.arg("--config").arg(path);
        }
        None => {
            learner_cmd.arg("--preset").arg(&args.preset);
        }
    }
    for (flag, value) in [
        ("--steps", args.steps.map(|v| v.to_string())),
        ("--seed", args.seed.map(|v| v.to_string())),
        ("--actors", args.actors.map(|v| v.to_string())),
        ("--envs", args.envs.map(|v| v.to_string())),
    ] {
        if let Some(v) = value {
            learner_cmd.arg(flag).arg(v);
        }
    }
    if args.resume {
        learner_cmd.arg("--resume");
    }
    if args.resume_if_any {
        learner_cmd.arg("--resume-if-any");
    }
    let mut learner = learner_cmd.stdout(Stdio::piped()).spawn().context("cannot start the learner process")?;
    let stdout = learner.stdout.take().context("the learner has no stdout")?;
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).context("cannot read the learner's address")?;
    let Some(addr) = line.trim().strip_prefix("listening on ") else {
        let status = learner.wait()?;
        bail!("the learner did not start ({status}); see its message above");
    };
    let url = format!("http://{addr}");
    let mut spawn_actor = |id: usize| {
        let mut actor_cmd = Command::new(&exe);
        plaintext_env(&mut actor_cmd);
        actor_cmd
            .args([
                "actor",
                "--learner",
                &url,
                "--transport",
                if shm { "shm" } else { "grpc" },
                "--id",
                &id.to_string(),
                "--quiet",
            ])
            .stdout(Stdio::null())
            .spawn()
    };
    let mut actors = Vec::new();
    for id in 0..config.run.actors {
        match spawn_actor(id) {
            Ok(c) => actors.push(c),
            Err(e) => {
                interrupt(&learner);
                for a in &mut actors {
                    let _ = a.kill();
                }
                let _ = learner.wait();
                bail!("cannot start actor process {id}: {e}");
            }
        }
    }
    let mut evaluator = match follow {
        Some(eval_out) => {
            let name = out.file_name().map_or_else(|| "run".into(), |n| n.to_string_lossy().into_owned());
            let eval_out = eval_out.unwrap_or_else(|| std::path::Path::new("evals").join(name));
            match start_evaluator(&exe, &url, &eval_out, args.quiet) {
                Ok(e) => Some(e),
                Err(e) => {
                    interrupt(&learner);
                    for a in &mut actors {
                        let _ = a.kill();
                    }
                    let _ = learner.wait();
                    return Err(e);
                }
            }
        }
        None => None,
    };
    let stop = stop_flag("stopping the learner and the actors")?;
    let mut progress = Progress::new(config.run.total_steps, 0, args.quiet);
    let rt = runtime()?;
    let plaintext = ClientTlsArgs { tls_ca: None, tls_cert: None, tls_key: None };
    let mut status_client = rt.block_on(client(&url, None, &plaintext)).ok();
    let mut forwarded = false;
    let mut actors = Supervisor::new(actors);
    let learner_status = loop {
        if let Some(status) = learner.try_wait()? {
            break status;
        }
        if stop.load(Ordering::SeqCst) && !forwarded {
            actors.stop_restarting();
            interrupt(&learner);
            for a in actors.running() {
                interrupt(a);
            }
            if let Some(e) = &evaluator {
                interrupt(&e.child);
            }
            forwarded = true;
        }
        if let Some(e) = &evaluator {
            e.show(&progress);
        }
        if !forwarded {
            // A crashed actor is restarted with backoff, up to a cap
            // (`supervise`); each event is said once.
            for event in actors.poll(Instant::now(), &mut spawn_actor)? {
                progress.println(&supervise::describe(&event));
            }
        }
        if !forwarded && !actors.any_left() && actors.given_up() > 0 {
            // Nobody is left to train with (for example shm refused by the
            // learner): stop instead of waiting for actors forever.
            progress.finish();
            interrupt(&learner);
            let _ = learner.wait();
            let hint = if shm { "; --transport grpc avoids shared memory" } else { "" };
            bail!("every actor process failed (their messages are above){hint}");
        }
        if let Some(c) = status_client.as_mut()
            && let Ok(s) = rt.block_on(c.get_status(v1::StatusRequest {}))
        {
            let s = s.into_inner();
            let message = format!(
                "{}  {} actors  return {:.2}  rate error {:.3} rad/s{}",
                s.phase,
                s.actors.iter().filter(|a| a.connected).count(),
                s.recent_episode_return,
                s.recent_rate_error_rad_s,
                write_failures_note(s.write_failures_in_a_row, s.write_failures_total)
            );
            progress.update(s.env_steps, s.trained_steps_per_s, &message);
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    progress.finish();
    // The actors exit when the learner's parameter stream ends; give them a
    // moment, then make sure.
    let deadline = Instant::now() + Duration::from_secs(5);
    for a in actors.running() {
        while a.try_wait()?.is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        if a.try_wait()?.is_none() {
            let _ = a.kill();
            let _ = a.wait();
        }
    }
    if let Some(e) = evaluator.as_mut() {
        // It has every checkpoint (the learner waited for its downloads)
        // and finishes evaluating them.
        let status = loop {
            e.show(&progress);
            if let Some(s) = e.child.try_wait()? {
                break s;
            }
            // Interrupted, or the learner failed (it would wait for the
            // learner's return forever): stop it.
            if (stop.load(Ordering::SeqCst) || !learner_status.success()) && !forwarded {
                interrupt(&e.child);
                forwarded = true;
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        if let Some(reader) = e.reader.take() {
            let _ = reader.join();
        }
        e.show(&progress);
        if !status.success() && !forwarded {
            progress.println(&format!("the evaluator exited with {status}"));
        }
    }
    if !learner_status.success() {
        bail!("the learner exited with {learner_status}");
    }
    if args.quiet {
        return Ok(());
    }
    if let Some((_, checkpoint)) = store::latest_valid(&out.join("checkpoints"))? {
        let (agent, cfg) = eeac_common::agent::Agent::from_checkpoint(&checkpoint)?;
        let plane = if shm { "shared memory" } else { "gRPC" };
        eprintln!("trained to step {} over {plane} with {} actor processes", checkpoint.meta.step, config.run.actors);
        report_final(&cfg, &agent)?;
    }
    Ok(())
}
