//! Running controllers on the task: evaluation, traces and PID tuning.
//!
//! Episode `i` of an evaluation with seed `s` runs in an environment seeded
//! with `seed::derive(s, &[EVAL_STREAM, i])`, so every controller evaluated
//! with the same seed meets the same targets and the same noise.

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::env::{ACT_DIM, Env};
use crate::error::Error;
use crate::error::Result;
use crate::metrics::{EpisodeMetrics, EpisodeRecorder, Summary};
use crate::observation::ObsConfig;
use crate::pid::{PidController, PidGains, ResidualConfig};
use crate::reward::RewardKind;
use crate::seed;
use crate::task::Suite;

/// Stream index that separates evaluation seeds from training seeds.
pub const EVAL_STREAM: u64 = 0xE7A1;

/// Anything that turns observations into PWM duties.
pub trait Controller {
    /// Forgets everything about the previous episode.
    fn reset(&mut self);
    /// Duties for observation `obs` (the paper's 7 values, then the
    /// configured extensions of [`crate::observation`]). Classical
    /// controllers also get the target in force (rad/s); a learned policy
    /// sees only `obs`.
    fn act(&mut self, obs: &[f32], target_rad_s: [f64; 3]) -> [f32; ACT_DIM];
    /// What the controller observes, if it decides that itself (a learned
    /// policy reads the `[obs]` layout it was trained with); `None`: it
    /// takes whatever the configuration gives.
    fn observation(&self) -> Option<&ObsConfig> {
        None
    }
    /// Observation values the controller reads, if it needs a fixed number.
    fn obs_dim(&self) -> Option<usize> {
        None
    }
    /// The PID its duties are added to (`[residual]`), if the controller
    /// decides that itself (a learned policy takes its run's; a classical
    /// controller none, whatever the configuration says); `None`: whatever
    /// the configuration gives.
    fn residual(&self) -> Option<ResidualConfig> {
        None
    }
}

impl Controller for PidController {
    fn reset(&mut self) {
        PidController::reset(self);
    }

    fn act(&mut self, obs: &[f32], target_rad_s: [f64; 3]) -> [f32; ACT_DIM] {
        self.update_from_observation(obs, target_rad_s)
    }

    fn residual(&self) -> Option<ResidualConfig> {
        Some(ResidualConfig::off())
    }
}

/// A controller that holds one duty on every motor (the "do nothing"
/// reference a learned policy must beat).
#[derive(Clone, Copy, Debug)]
pub struct ConstantController {
    /// Duty held on all four motors.
    pub duty: f32,
}

impl Controller for ConstantController {
    fn reset(&mut self) {}

    fn act(&mut self, _obs: &[f32], _target_rad_s: [f64; 3]) -> [f32; ACT_DIM] {
        [self.duty; ACT_DIM]
    }

    fn residual(&self) -> Option<ResidualConfig> {
        Some(ResidualConfig::off())
    }
}

/// One row of a per-step trace.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TraceRow {
    /// Time at the end of the step, s.
    pub t_s: f64,
    /// The observation the controller acted on at this step, in the layout
    /// of [`crate::observation`] (the paper's 7 values, then the configured
    /// extensions), so that anything run outside eeac can be fed exactly
    /// what eeac's controller saw.
    pub obs: Vec<f32>,
    /// Target rates, rad/s.
    pub target_rad_s: [f64; 3],
    /// True body rates, rad/s.
    pub omega_rad_s: [f64; 3],
    /// Rotor speeds, rad/s.
    pub rotor_rad_s: [f64; 4],
    /// Duty the controller asked for.
    pub action: [f64; 4],
    /// Duty applied after actuator noise and clipping.
    pub applied_action: [f64; 4],
    /// Reward of the configured kind.
    pub reward: f64,
}

/// Column names of [`TraceRow`] as written to CSV, before the observation
/// columns (see [`trace_header`]).
pub const TRACE_HEADER: &str = "t_s,target_roll_rad_s,target_pitch_rad_s,target_yaw_rad_s,\
omega_roll_rad_s,omega_pitch_rad_s,omega_yaw_rad_s,rotor1_rad_s,rotor2_rad_s,rotor3_rad_s,rotor4_rad_s,\
action1,action2,action3,action4,applied1,applied2,applied3,applied4,reward";

/// The whole CSV header of a trace whose observations hold `obs_dim`
/// values: [`TRACE_HEADER`], then `obs0` … `obs{obs_dim − 1}`.
pub fn trace_header(obs_dim: usize) -> String {
    let mut header = TRACE_HEADER.to_owned();
    for k in 0..obs_dim {
        header.push_str(&format!(",obs{k}"));
    }
    header
}

impl TraceRow {
    /// The row as CSV fields in [`trace_header`] order. Every number is
    /// written in the shortest form that reads back to the same value, so
    /// the observation and the commanded action (both `f32`) are exact.
    pub fn to_csv(&self) -> String {
        let mut fields = vec![self.t_s];
        fields.extend(self.target_rad_s);
        fields.extend(self.omega_rad_s);
        fields.extend(self.rotor_rad_s);
        fields.extend(self.action);
        fields.extend(self.applied_action);
        fields.push(self.reward);
        fields.extend(self.obs.iter().map(|&o| f64::from(o)));
        fields.iter().map(|v| format!("{v}")).collect::<Vec<_>>().join(",")
    }
}

/// Runs `controller` for `episodes` episodes and returns each episode's
/// metrics. If `trace` is given, the first episode's steps are appended.
///
/// A controller that names its own observation layout
/// ([`Controller::observation`]) gets it in place of `config.obs`, and one
/// that names its residual PID ([`Controller::residual`]) gets that in
/// place of `config.residual` (what a
/// policy observes draws nothing from the episode's generator, so every
/// controller still meets the same targets and noise); one whose width
/// differs from the environment's is refused before anything runs.
pub fn evaluate(
    config: &Config,
    controller: &mut dyn Controller,
    episodes: usize,
    seed: u64,
    mut trace: Option<&mut Vec<TraceRow>>,
) -> Result<Vec<EpisodeMetrics>> {
    // What the controller decides itself, where it differs from `config`.
    let obs = controller.observation().filter(|o| **o != config.obs).cloned();
    let residual = controller.residual().filter(|r| *r != config.residual);
    let own;
    let config = if obs.is_some() || residual.is_some() {
        own = Config {
            obs: obs.unwrap_or_else(|| config.obs.clone()),
            residual: residual.unwrap_or_else(|| config.residual.clone()),
            ..config.clone()
        };
        &own
    } else {
        config
    };
    if let Some(dim) = controller.obs_dim().filter(|d| *d != config.obs.dim()) {
        return Err(Error::ObservationWidth { controller: dim, env: config.obs.dim() });
    }
    let k_t = config.sim.airframe.thrust_coefficient_n_s2_per_rad2;
    let is_eeac = config.reward.kind == RewardKind::Eeac;
    let mut out = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let mut env = Env::new(config, seed::derive(seed, &[EVAL_STREAM, i as u64]));
        controller.reset();
        let mut recorder = EpisodeRecorder::new(&config.metrics, k_t, env.dt_s(), is_eeac);
        let mut obs = env.observation().to_vec();
        for _ in 0..env.episode_steps() {
            let target = env.target_rad_s();
            let action = controller.act(&obs, target);
            let step = env.step(action)?;
            recorder.record(&step.info);
            if let Some(rows) = trace.as_deref_mut().filter(|_| i == 0) {
                rows.push(TraceRow {
                    t_s: f64::from(step.info.step_in_episode) * env.dt_s(),
                    obs: obs.clone(),
                    target_rad_s: step.info.target_rad_s,
                    omega_rad_s: step.info.omega_rad_s,
                    rotor_rad_s: step.info.rotor_after_rad_s,
                    action: action.map(f64::from),
                    applied_action: step.info.applied_action,
                    reward: f64::from(step.reward),
                });
            }
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        out.push(recorder.finish());
    }
    Ok(out)
}

/// The result of [`tune_pid`].
#[derive(Clone, Debug)]
pub struct TuneReport {
    /// Best gains found.
    pub gains: PidGains,
    /// Objective (mean MAE on the step suite, rad/s) of the starting gains.
    pub start_mae_rad_s: f64,
    /// Objective of the best gains.
    pub best_mae_rad_s: f64,
    /// Objective evaluations made.
    pub evaluations: usize,
}

/// Retunes PID gains by coordinate search on the `step` suite with actuator
/// noise off: for each axis and term in turn, multiply the gain by 1.5 or
/// 1/1.5 while the mean MAE over `episodes` episodes falls, for `rounds`
/// rounds. A zero gain is first tried at a small positive value. `progress`
/// is called after each evaluation with the count and the best MAE so far.
pub fn tune_pid(
    config: &Config,
    start: PidGains,
    episodes: usize,
    seed: u64,
    rounds: usize,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<TuneReport> {
    let mut task_config = config.clone();
    task_config.task.suite = Suite::Step;
    task_config.actuator_noise.enabled = false;
    let evaluations = std::cell::Cell::new(0usize);
    let objective = |gains: &PidGains| -> Result<f64> {
        let mut pid = PidController::new(gains.clone(), task_config.sim.dt_s);
        let metrics = evaluate(&task_config, &mut pid, episodes, seed, None)?;
        evaluations.set(evaluations.get() + 1);
        Ok(Summary::of(&metrics).mae_rad_s)
    };
    let start_mae = objective(&start)?;
    let (mut best, mut best_mae) = (start.clone(), start_mae);
    for _ in 0..rounds {
        for axis in 0..3 {
            for term in 0..3 {
                for _ in 0..8 {
                    let current = best.axis(axis)[term];
                    let candidates: Vec<f64> = if current == 0.0 {
                        // Start a zero term at 1/1000 (D) or 1 (I) of P.
                        let p = best.axis(axis)[0].max(1.0);
                        vec![p * if term == 2 { 1e-3 } else { 1.0 }]
                    } else {
                        vec![current * 1.5, current / 1.5]
                    };
                    let mut improved = false;
                    for value in candidates {
                        let mut trial = best.clone();
                        trial.axis_mut(axis)[term] = value;
                        let mae = objective(&trial)?;
                        if mae < best_mae * (1.0 - 1e-4) {
                            best = trial;
                            best_mae = mae;
                            improved = true;
                            break;
                        }
                    }
                    progress(evaluations.get(), best_mae);
                    if !improved {
                        break;
                    }
                }
            }
        }
    }
    Ok(TuneReport { gains: best, start_mae_rad_s: start_mae, best_mae_rad_s: best_mae, evaluations: evaluations.get() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::{Agent, PolicyController};

    fn step_suite() -> Config {
        let mut c = Config::default();
        c.task.suite = Suite::Step;
        c.actuator_noise.enabled = false;
        c
    }

    /// The retuned gains track the step suite visibly better than GymFC's:
    /// lower MAE on every axis, small overshoot, and every change settles.
    #[test]
    fn retuned_pid_tracks_the_step_suite() {
        let config = step_suite();
        let run = |gains: PidGains| {
            let mut pid = PidController::new(gains, config.sim.dt_s);
            Summary::of(&evaluate(&config, &mut pid, 6, 11, None).expect("finite actions"))
        };
        let (iris, gymfc) = (run(PidGains::iris()), run(PidGains::gymfc()));
        assert!(iris.mae_rad_s < 0.85 * gymfc.mae_rad_s, "{} vs {}", iris.mae_rad_s, gymfc.mae_rad_s);
        for a in 0..2 {
            assert!(iris.mae_axis_rad_s[a] < gymfc.mae_axis_rad_s[a], "axis {a}");
            let r = iris.step_response[a];
            assert!(r.count > 0 && r.rose_fraction == 1.0, "axis {a}: {r:?}");
            assert!(r.mean_overshoot_pct < 10.0, "axis {a}: {r:?}");
            assert!(r.mean_rise_time_s < 0.2, "axis {a}: {r:?}");
        }
        assert!(iris.step_response[2].mean_overshoot_pct < 10.0, "{:?}", iris.step_response[2]);
    }

    /// Doing nothing scores the MAE of the targets themselves: E|U(−2π, 2π)|
    /// = π on every axis.
    #[test]
    fn constant_controller_scores_the_target_magnitude() {
        let mut config = Config::default();
        config.actuator_noise.enabled = false;
        let mut c = ConstantController { duty: 0.5 };
        let s = Summary::of(&evaluate(&config, &mut c, 400, 2, None).expect("finite"));
        // 1200 uniform draws: standard error of the mean of |U| is
        // π/√3/√1200 ≈ 0.05; allow four.
        assert!((s.mae_rad_s - std::f64::consts::PI).abs() < 0.2, "{}", s.mae_rad_s);
        assert!(s.mean_motor_delta_rpm > 0.0);
    }

    #[test]
    fn same_seed_same_metrics_and_trace() {
        let config = Config::default();
        let mut a = Vec::new();
        let mut b = Vec::new();
        let mut pid = PidController::new(PidGains::iris(), 0.001);
        let m1 = evaluate(&config, &mut pid, 3, 5, Some(&mut a)).expect("finite");
        let m2 = evaluate(&config, &mut pid, 3, 5, Some(&mut b)).expect("finite");
        assert_eq!(m1, m2);
        assert_eq!(a, b);
        assert_eq!(a.len(), 1000);
        assert!((a[999].t_s - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_policy_observes_its_own_layout_and_a_wrong_width_is_refused() {
        let trained = Config {
            obs: ObsConfig { error_integral: true, previous_action: true, ..Default::default() },
            ..Config::default()
        };
        let agent = Agent::new(&trained);
        // Evaluated in a configuration of the paper's 7 values: its own 14 are used.
        let mut own = PolicyController::trained_with(&agent, &trained);
        let with_own = evaluate(&Config::default(), &mut own, 1, 3, None).expect("its own layout");
        let mut same = PolicyController::trained_with(&agent, &trained);
        assert_eq!(evaluate(&trained, &mut same, 1, 3, None).expect("same layout"), with_own);
        // Without its layout, the width mismatch is an error, not a panic.
        let err = evaluate(&Config::default(), &mut PolicyController::new(&agent), 1, 3, None).expect_err("7 vs 14");
        assert!(err.to_string().contains("14 values, the environment writes 7"), "{err}");
    }

    #[test]
    fn a_residual_policy_flies_on_its_own_pid_and_the_pid_never_on_one() {
        let off = Config {
            actuator_noise: crate::noise::ActuatorNoiseConfig { enabled: false, ..Default::default() },
            ..Config::default()
        };
        let on =
            Config { residual: ResidualConfig { enabled: true, throttle: 0.3, ..Default::default() }, ..off.clone() };
        // The PID baseline takes no residual PID, whatever the
        // configuration says.
        let mut pid = PidController::new(on.pid.clone(), on.sim.dt_s);
        let baseline = evaluate(&off, &mut pid, 2, 7, None).expect("finite");
        assert_eq!(evaluate(&on, &mut pid, 2, 7, None).expect("finite"), baseline);
        // A policy trained on the residual adds its actions to its PID
        // wherever it is evaluated, so it flies the same in both...
        let agent = Agent::new(&on);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let in_off =
            evaluate(&off, &mut PolicyController::trained_with(&agent, &on), 1, 7, Some(&mut a)).expect("finite");
        let in_on =
            evaluate(&on, &mut PolicyController::trained_with(&agent, &on), 1, 7, Some(&mut b)).expect("finite");
        assert_eq!(in_off, in_on);
        assert_eq!(a, b);
        // ... and the duty it applies is not its action: the PID's is in it
        // (about 0.3 of duty around which the untrained policy adds its own).
        let away = a
            .iter()
            .filter(|r| (0..ACT_DIM).any(|i| (r.applied_action[i] - r.action[i].clamp(0.0, 1.0)).abs() > 0.05))
            .count();
        assert!(away > a.len() / 2, "the PID's duty is in {away} of {} steps", a.len());
        // A policy trained without it takes none in a residual configuration.
        let plain = Agent::new(&off);
        let (mut c, mut d) = (Vec::new(), Vec::new());
        evaluate(&on, &mut PolicyController::trained_with(&plain, &off), 1, 7, Some(&mut c)).expect("finite");
        evaluate(&off, &mut PolicyController::trained_with(&plain, &off), 1, 7, Some(&mut d)).expect("finite");
        assert_eq!(c, d);
    }
}
