//! What the service reports about its run: `GetStatus`, the snapshot
//! `/metrics` renders, the counters each update moves, and the evaluations
//! followers report (`ReportEvaluation`).

use std::time::Instant;

use eeac_proto::v1;
use tonic::Status;

use super::{QUIET_AFTER, Shared};
use crate::driver::UpdateReport;
use crate::store;

impl Shared {
    /// `GetStatus`: the run, its actors and its counters as they are now.
    pub(super) fn status(&self) -> v1::Status {
        let s = self.state();
        let now = Instant::now();
        let actors = s
            .actors
            .iter()
            .map(|(id, a)| v1::ActorStatus {
                id: *id,
                host: a.host.clone(),
                transport: a.transport,
                steps: a.steps,
                lag: a.lag,
                last_seen_s_ago: now.duration_since(a.last_seen).as_secs_f64(),
                connected: a.connected && now.duration_since(a.last_seen) < QUIET_AFTER,
                left_out: !a.participating,
            })
            .collect();
        let uptime = self.started.elapsed().as_secs_f64();
        v1::Status {
            run_id: self.run_id.clone(),
            phase: s.phase.to_owned(),
            env_steps: s.env_steps,
            total_steps: self.config.run.total_steps,
            updates: s.updates,
            policy_version: s.version,
            collected_steps_per_s: s.collected_steps as f64 / uptime.max(1e-9),
            trained_steps_per_s: s.trained_steps_per_s,
            actors,
            rejected: s.rejected.iter().map(|(k, v)| v1::RejectCount { reason: (*k).to_owned(), count: *v }).collect(),
            dropped_chunks: s.dropped,
            recent_episode_return: s.recent_return,
            recent_rate_error_rad_s: s.recent_rate_error,
            latest_checkpoint_step: s.latest_checkpoint,
            uptime_s: uptime,
            mode: format!("{:?}", self.config.run.mode).to_lowercase(),
            lag_min: s.lag.0,
            lag_mean: s.lag.1,
            lag_max: s.lag.2,
            latest_evaluation: s.evaluation.clone(),
            planned_actors: u32::try_from(self.config.run.actors).unwrap_or(u32::MAX),
            started_with_actors: u32::try_from(s.started_with_actors).unwrap_or(u32::MAX),
            write_failures_in_a_row: s.writes.in_a_row,
            write_failures_total: s.writes.total,
            last_write_error: s.writes.last_error.clone(),
        }
    }

    /// The state `/metrics` reports, read as `GetStatus` reads it.
    pub(super) fn metrics_snapshot(&self) -> crate::metrics::Snapshot {
        let dir = self.out.join("checkpoints");
        let newest = store::list(&dir).ok().and_then(|l| l.last().map(|(_, p)| p.clone()));
        let checkpoint_age_s = newest
            .and_then(|p| std::fs::metadata(p).ok())
            .and_then(|m| m.modified().ok())
            .map(|t| t.elapsed().map_or(0.0, |d| d.as_secs_f64()));
        let s = self.state();
        let now = Instant::now();
        crate::metrics::Snapshot {
            env_steps: s.env_steps,
            collected_steps: s.collected_steps,
            steps_per_s: s.trained_steps_per_s,
            updates: s.updates,
            policy_version: s.version,
            connected_actors: s
                .actors
                .values()
                .filter(|a| a.connected && now.duration_since(a.last_seen) < QUIET_AFTER)
                .count() as u64,
            registered_actors: s.actors.len() as u64,
            lag: s.lag,
            refused: s.rejected.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect(),
            dropped: s.dropped,
            checkpoint_step: s.latest_checkpoint,
            checkpoint_age_s,
            phase: s.phase.to_owned(),
            write_failures: s.writes.total,
            write_failures_in_a_row: s.writes.in_a_row,
        }
    }

    /// Takes one update's figures into the status and the metrics.
    pub(super) fn record_update(&self, r: &UpdateReport) {
        {
            let mut s = self.state();
            s.env_steps = r.stats.global_step;
            s.updates += 1;
            s.trained_steps_per_s = r.steps_per_s;
            s.dropped += r.dropped as u64;
            if let Some(v) = r.episodic_return {
                s.recent_return = v;
            }
            if let Some(v) = r.rate_error_rad_s {
                s.recent_rate_error = v;
            }
            if let Some(c) = r.checkpoint_step {
                s.latest_checkpoint = c;
            }
            s.lag = r.lag;
            s.writes.clone_from(&r.writes);
        }
        self.metrics.observe_update(r.update_s);
    }

    /// `ReportEvaluation`: keeps a follower's result for an announced
    /// checkpoint if it is the newest; refuses values that cannot be.
    pub(super) fn report_evaluation(&self, e: v1::Evaluation) -> std::result::Result<(), Status> {
        if !self.ledger.borrow().checkpoints.iter().any(|c| c.step == e.step) {
            return Err(Status::invalid_argument(format!("no checkpoint at step {} was announced", e.step)));
        }
        if ![e.mae_rad_s, e.energy_mech_j, e.mean_motor_delta_rpm].iter().all(|v| v.is_finite() && *v >= 0.0) {
            return Err(Status::invalid_argument("an evaluation's values must be finite and non-negative"));
        }
        if e.suite.len() > 16 || e.episodes == 0 {
            return Err(Status::invalid_argument("an evaluation needs a suite name and at least one episode"));
        }
        let mut s = self.state();
        // An older checkpoint's result never replaces a newer one's.
        if s.evaluation.as_ref().is_none_or(|have| e.step >= have.step) {
            s.evaluation = Some(e);
        }
        Ok(())
    }
}
