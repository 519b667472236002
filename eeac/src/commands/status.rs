//! `eeac status`: a learner's status (`GetStatus`), as a table or JSON,
//! once or every second.

use std::time::Duration;

use anyhow::Result;
use clap::Args;
use eeac_proto::v1;
use serde::Serialize;

use crate::client::{client, rpc, runtime};
use crate::options::ClientTlsArgs;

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
pub fn exec(args: StatusArgs) -> Result<()> {
    runtime()?.block_on(async {
        let mut c = client(&args.learner, args.auth_token.as_deref(), &args.tls.files()).await?;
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
