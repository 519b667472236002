//! Metrics of docs/reference/simulator.md §6, per episode and averaged over episodes.
//!
//! * `mae_rad_s` — mean over time and axes of |Ω − Ω*| (true rates), and per
//!   axis.
//! * `mean_motor_rpm` — mean rotor speed over time and motors.
//! * `mean_motor_delta_rpm` — mean over time and motors of |ω_t − ω_{t−1}|.
//! * `mean_reward` (the configured kind), `mean_reward_eeac`,
//!   `mean_reward_gymfc` — mean per-step rewards.
//! * `energy_paper_j` — the paper's eq. (10), `P = C_P ρ n³ d⁵` per motor
//!   with n in rev/s (a power, W), summed over motors and integrated over the
//!   episode as Σ P·dt (J). `energy_paper_sum` is the plain Σ P over steps,
//!   comparable with the paper's Fig. 8 (which plots a per-step sum; its
//!   units are W·steps). The paper's constants (C_P = 2π·1.38e-3,
//!   ρ = 1.275 kg/m³, d = 0.1 m) do not match the Iris thrust model: hover
//!   gives 0.9 W, below the momentum-theory minimum, so read it as a relative
//!   effort measure ∝ Σ ω³.
//! * `energy_mech_j`, `mean_mech_power_w` — the shaft power the rotor model
//!   itself implies, `Σ_i Q_i ω_i` with `Q_i = k_q k_T ω_i²`, integrated.
//!   The torque constant `k_q` is configuration (`metrics.mech_moment_constant_m`;
//!   PX4's header default 0.016 m gives ≈ 190 W at Iris hover).
//! * Step response per axis and target change: rise time (10 → 90 % of the
//!   step), overshoot (% of the step beyond the new target), settling time
//!   (after which the rate stays within ±10 % of the step around the target).
//!   Changes smaller than [`MIN_STEP_RAD_S`] are skipped.

use serde::{Deserialize, Serialize};

use crate::env::StepInfo;
use crate::error::Result;
use crate::units::{rad_s_to_rev_s, rad_s_to_rpm};
use crate::validate::{Validate, check_positive, join};

/// Target changes smaller than this (rad/s) are not scored as step responses.
pub const MIN_STEP_RAD_S: f64 = 0.5;

/// Constants of the energy measures (`[metrics]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// Rotor torque per unit thrust for the mechanical power, m.
    pub mech_moment_constant_m: f64,
    /// Paper eq. (10): power coefficient C_P = 2π·C_Q, C_Q = 1.38e-3 (GymFC).
    pub paper_power_coefficient: f64,
    /// Paper eq. (10): air density, kg/m³ (sea level, 0 °C).
    pub paper_air_density_kg_m3: f64,
    /// Paper eq. (10): propeller diameter, m (the paper's 10 cm).
    pub paper_propeller_diameter_m: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            mech_moment_constant_m: 0.016,
            paper_power_coefficient: std::f64::consts::TAU * 1.38e-3,
            paper_air_density_kg_m3: 1.275,
            paper_propeller_diameter_m: 0.1,
        }
    }
}

impl Validate for MetricsConfig {
    fn validate(&self, key: &str) -> Result<()> {
        check_positive(&join(key, "mech_moment_constant_m"), self.mech_moment_constant_m)?;
        check_positive(&join(key, "paper_power_coefficient"), self.paper_power_coefficient)?;
        check_positive(&join(key, "paper_air_density_kg_m3"), self.paper_air_density_kg_m3)?;
        check_positive(&join(key, "paper_propeller_diameter_m"), self.paper_propeller_diameter_m)
    }
}

impl MetricsConfig {
    /// Paper eq. (10) power of one rotor at `omega_rad_s`, W.
    pub fn paper_power_w(&self, omega_rad_s: f64) -> f64 {
        let n = rad_s_to_rev_s(omega_rad_s);
        self.paper_power_coefficient
            * self.paper_air_density_kg_m3
            * n.powi(3)
            * self.paper_propeller_diameter_m.powi(5)
    }

    /// Shaft power of one rotor at `omega_rad_s` for thrust coefficient
    /// `k_t`, W: `Q ω = k_q k_T ω³`.
    pub fn mech_power_w(&self, omega_rad_s: f64, k_t: f64) -> f64 {
        self.mech_moment_constant_m * k_t * omega_rad_s.powi(3)
    }
}

/// Step response of one axis to one target change.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepResponse {
    /// 0 roll, 1 pitch, 2 yaw.
    pub axis: usize,
    /// Time of the change from the start of the episode, s.
    pub at_s: f64,
    /// Target before and after, rad/s.
    pub from_rad_s: f64,
    /// Target after the change, rad/s.
    pub to_rad_s: f64,
    /// 10 → 90 % rise time, s (`None` if 90 % was never reached).
    pub rise_time_s: Option<f64>,
    /// Largest excursion past the new target, % of the step (≥ 0).
    pub overshoot_pct: f64,
    /// Time after the change from which the rate stays within ±10 % of the
    /// step around the target, s (`None` if it never settles).
    pub settling_time_s: Option<f64>,
}

/// Metrics of one episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Steps in the episode.
    pub steps: u32,
    /// Mean absolute rate error over time and axes, rad/s.
    pub mae_rad_s: f64,
    /// Mean absolute rate error per axis (roll, pitch, yaw), rad/s.
    pub mae_axis_rad_s: [f64; 3],
    /// Mean rotor speed, RPM.
    pub mean_motor_rpm: f64,
    /// Mean absolute rotor speed change per step, RPM.
    pub mean_motor_delta_rpm: f64,
    /// Mean reward of the configured kind.
    pub mean_reward: f64,
    /// Mean `eeac` reward.
    pub mean_reward_eeac: f64,
    /// Mean `gymfc` reward.
    pub mean_reward_gymfc: f64,
    /// Paper eq. (10) integrated over the episode, J.
    pub energy_paper_j: f64,
    /// Paper eq. (10) summed over steps (the paper's Fig. 8 measure), W·steps.
    pub energy_paper_sum: f64,
    /// Shaft energy from the rotor model, J.
    pub energy_mech_j: f64,
    /// Mean shaft power, W.
    pub mean_mech_power_w: f64,
    /// Step responses to the target changes of the `step` suite.
    pub step_responses: Vec<StepResponse>,
}

/// Accumulates one episode's steps into [`EpisodeMetrics`].
#[derive(Clone, Debug)]
pub struct EpisodeRecorder {
    /// Energy constants.
    config: MetricsConfig,
    /// Thrust coefficient of the airframe, N/(rad/s)².
    k_t: f64,
    /// Step, s.
    dt_s: f64,
    /// Whether the configured reward is `eeac` (else `gymfc`).
    reward_is_eeac: bool,
    /// Running sums.
    steps: u32,
    abs_error: [f64; 3],
    motor_speed: f64,
    motor_delta: f64,
    reward_eeac: f64,
    reward_gymfc: f64,
    paper_power: f64,
    mech_power: f64,
    /// Target and true rate per step, for step responses.
    trace: Vec<([f64; 3], [f64; 3])>,
}

impl EpisodeRecorder {
    /// A recorder for an episode of an airframe with thrust coefficient `k_t`.
    pub fn new(config: &MetricsConfig, k_t: f64, dt_s: f64, reward_is_eeac: bool) -> EpisodeRecorder {
        EpisodeRecorder {
            config: config.clone(),
            k_t,
            dt_s,
            reward_is_eeac,
            steps: 0,
            abs_error: [0.0; 3],
            motor_speed: 0.0,
            motor_delta: 0.0,
            reward_eeac: 0.0,
            reward_gymfc: 0.0,
            paper_power: 0.0,
            mech_power: 0.0,
            trace: Vec::new(),
        }
    }

    /// Adds one step.
    pub fn record(&mut self, info: &StepInfo) {
        self.steps += 1;
        for a in 0..3 {
            self.abs_error[a] += (info.omega_rad_s[a] - info.target_rad_s[a]).abs();
        }
        for i in 0..4 {
            let w = info.rotor_after_rad_s[i];
            self.motor_speed += w;
            self.motor_delta += (w - info.rotor_before_rad_s[i]).abs();
            self.paper_power += self.config.paper_power_w(w);
            self.mech_power += self.config.mech_power_w(w, self.k_t);
        }
        self.reward_eeac += info.reward_eeac;
        self.reward_gymfc += info.reward_gymfc;
        self.trace.push((info.target_rad_s, info.omega_rad_s));
    }

    /// The episode's metrics.
    pub fn finish(&self) -> EpisodeMetrics {
        let n = f64::from(self.steps.max(1));
        let mae_axis = self.abs_error.map(|s| s / n);
        let (eeac, gymfc) = (self.reward_eeac / n, self.reward_gymfc / n);
        EpisodeMetrics {
            steps: self.steps,
            mae_rad_s: mae_axis.iter().sum::<f64>() / 3.0,
            mae_axis_rad_s: mae_axis,
            mean_motor_rpm: rad_s_to_rpm(self.motor_speed / (4.0 * n)),
            mean_motor_delta_rpm: rad_s_to_rpm(self.motor_delta / (4.0 * n)),
            mean_reward: if self.reward_is_eeac { eeac } else { gymfc },
            mean_reward_eeac: eeac,
            mean_reward_gymfc: gymfc,
            energy_paper_j: self.paper_power * self.dt_s,
            energy_paper_sum: self.paper_power,
            energy_mech_j: self.mech_power * self.dt_s,
            mean_mech_power_w: self.mech_power / n,
            step_responses: step_responses(&self.trace, self.dt_s),
        }
    }
}

/// Finds every target change in `trace` (target, true rate per step) and
/// measures each axis' response until the next change or the end.
pub fn step_responses(trace: &[([f64; 3], [f64; 3])], dt_s: f64) -> Vec<StepResponse> {
    let changes: Vec<usize> = (1..trace.len()).filter(|&k| trace[k].0 != trace[k - 1].0).collect();
    let mut out = Vec::new();
    for (c, &start) in changes.iter().enumerate() {
        let end = changes.get(c + 1).copied().unwrap_or(trace.len());
        for axis in 0..3 {
            let from = trace[start - 1].0[axis];
            let to = trace[start].0[axis];
            let size = to - from;
            if size.abs() < MIN_STEP_RAD_S {
                continue;
            }
            // Response normalised so that the old target is 0 and the new 1.
            let y: Vec<f64> = trace[start..end].iter().map(|(_, o)| (o[axis] - from) / size).collect();
            let first = |level: f64| y.iter().position(|v| *v >= level);
            let rise = match (first(0.1), first(0.9)) {
                (Some(a), Some(b)) => Some((b - a) as f64 * dt_s),
                _ => None,
            };
            let peak = y.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let overshoot = ((peak - 1.0) * 100.0).max(0.0);
            // Sample j is the rate at the end of step j after the change,
            // (j + 1)·dt after it; settling is the time of the first sample
            // of the final in-band run.
            let last_out = y.iter().rposition(|v| (v - 1.0).abs() > 0.1);
            let settling = match last_out {
                None => Some(dt_s),
                Some(k) if k + 1 < y.len() => Some((k + 2) as f64 * dt_s),
                Some(_) => None,
            };
            out.push(StepResponse {
                axis,
                at_s: start as f64 * dt_s,
                from_rad_s: from,
                to_rad_s: to,
                rise_time_s: rise,
                overshoot_pct: overshoot,
                settling_time_s: settling,
            });
        }
    }
    out
}

/// Step-response statistics of one axis over many changes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    /// Number of scored changes.
    pub count: usize,
    /// Mean rise time over the changes that rose, s.
    pub mean_rise_time_s: f64,
    /// Fraction of changes that reached 90 %.
    pub rose_fraction: f64,
    /// Mean overshoot, %.
    pub mean_overshoot_pct: f64,
    /// Mean settling time over the changes that settled, s.
    pub mean_settling_time_s: f64,
    /// Fraction of changes that settled.
    pub settled_fraction: f64,
}

/// Metrics averaged over episodes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Episodes averaged.
    pub episodes: usize,
    /// Mean of the per-episode values, same names and units as
    /// [`EpisodeMetrics`].
    pub mae_rad_s: f64,
    /// Per-axis MAE, rad/s.
    pub mae_axis_rad_s: [f64; 3],
    /// Mean rotor speed, RPM.
    pub mean_motor_rpm: f64,
    /// Mean rotor speed change per step, RPM.
    pub mean_motor_delta_rpm: f64,
    /// Mean reward of the configured kind.
    pub mean_reward: f64,
    /// Mean `eeac` reward.
    pub mean_reward_eeac: f64,
    /// Mean `gymfc` reward.
    pub mean_reward_gymfc: f64,
    /// Paper energy per episode, J.
    pub energy_paper_j: f64,
    /// Paper energy summed over steps per episode, W·steps.
    pub energy_paper_sum: f64,
    /// Shaft energy per episode, J.
    pub energy_mech_j: f64,
    /// Mean shaft power, W.
    pub mean_mech_power_w: f64,
    /// Step-response statistics per axis (empty counts for `ep`).
    pub step_response: [StepStats; 3],
}

impl Summary {
    /// Averages `episodes`.
    pub fn of(episodes: &[EpisodeMetrics]) -> Summary {
        let n = episodes.len().max(1) as f64;
        let mean = |f: &dyn Fn(&EpisodeMetrics) -> f64| episodes.iter().map(f).sum::<f64>() / n;
        let step_response = std::array::from_fn(|axis| {
            let all: Vec<&StepResponse> =
                episodes.iter().flat_map(|e| e.step_responses.iter()).filter(|r| r.axis == axis).collect();
            let count = all.len();
            let mean_of = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
            let rises: Vec<f64> = all.iter().filter_map(|r| r.rise_time_s).collect();
            let settles: Vec<f64> = all.iter().filter_map(|r| r.settling_time_s).collect();
            let frac = |k: usize| if count == 0 { f64::NAN } else { k as f64 / count as f64 };
            StepStats {
                count,
                mean_rise_time_s: mean_of(&rises),
                rose_fraction: frac(rises.len()),
                mean_overshoot_pct: mean_of(&all.iter().map(|r| r.overshoot_pct).collect::<Vec<_>>()),
                mean_settling_time_s: mean_of(&settles),
                settled_fraction: frac(settles.len()),
            }
        });
        Summary {
            episodes: episodes.len(),
            mae_rad_s: mean(&|e| e.mae_rad_s),
            mae_axis_rad_s: std::array::from_fn(|a| mean(&|e| e.mae_axis_rad_s[a])),
            mean_motor_rpm: mean(&|e| e.mean_motor_rpm),
            mean_motor_delta_rpm: mean(&|e| e.mean_motor_delta_rpm),
            mean_reward: mean(&|e| e.mean_reward),
            mean_reward_eeac: mean(&|e| e.mean_reward_eeac),
            mean_reward_gymfc: mean(&|e| e.mean_reward_gymfc),
            energy_paper_j: mean(&|e| e.energy_paper_j),
            energy_paper_sum: mean(&|e| e.energy_paper_sum),
            energy_mech_j: mean(&|e| e.energy_mech_j),
            mean_mech_power_w: mean(&|e| e.mean_mech_power_w),
            step_response,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(target: [f64; 3], omega: [f64; 3], before: [f64; 4], after: [f64; 4]) -> StepInfo {
        StepInfo {
            target_rad_s: target,
            omega_rad_s: omega,
            rotor_before_rad_s: before,
            rotor_after_rad_s: after,
            reward_eeac: -0.5,
            reward_gymfc: -0.25,
            ..Default::default()
        }
    }

    /// docs/reference/simulator.md §7, check 6: constant hover energy equals the closed form.
    #[test]
    fn constant_hover_energy_matches_closed_form() {
        let cfg = MetricsConfig::default();
        let k_t = 5.84e-6;
        let w = 803.0;
        let mut rec = EpisodeRecorder::new(&cfg, k_t, 0.001, true);
        for _ in 0..1000 {
            rec.record(&info([0.0; 3], [0.0; 3], [w; 4], [w; 4]));
        }
        let m = rec.finish();
        let n = w / std::f64::consts::TAU;
        let paper_w = 4.0 * std::f64::consts::TAU * 1.38e-3 * 1.275 * n.powi(3) * 1e-5;
        assert!((m.energy_paper_j - paper_w * 1.0).abs() < 1e-9 * paper_w);
        assert!((m.energy_paper_sum - paper_w * 1000.0).abs() < 1e-9 * paper_w * 1000.0);
        // spec: "hover gives 0.9 W".
        assert!((paper_w - 0.92).abs() < 0.01, "{paper_w}");
        let mech_w = 4.0 * 0.016 * k_t * w.powi(3);
        assert!((m.mean_mech_power_w - mech_w).abs() < 1e-9 * mech_w);
        assert!((m.energy_mech_j - mech_w).abs() < 1e-9 * mech_w);
        // spec: "~190 W at Iris hover".
        assert!((mech_w - 193.0).abs() < 5.0, "{mech_w}");
        assert!((m.mean_motor_rpm - w * 60.0 / std::f64::consts::TAU).abs() < 1e-9);
        assert_eq!(m.mean_motor_delta_rpm, 0.0);
    }

    #[test]
    fn mae_delta_and_rewards_average_by_hand() {
        let mut rec = EpisodeRecorder::new(&MetricsConfig::default(), 5.84e-6, 0.001, false);
        rec.record(&info([1.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.0; 4], [10.0; 4]));
        rec.record(&info([1.0, 0.0, -1.0], [1.0, 0.5, -1.0], [10.0; 4], [30.0; 4]));
        let m = rec.finish();
        assert!((m.mae_axis_rad_s[0] - 0.5).abs() < 1e-15);
        assert!((m.mae_axis_rad_s[1] - 0.25).abs() < 1e-15);
        assert!((m.mae_axis_rad_s[2] - 0.5).abs() < 1e-15);
        assert!((m.mae_rad_s - 1.25 / 3.0).abs() < 1e-15);
        assert!((m.mean_motor_delta_rpm - rad_s_to_rpm(15.0)).abs() < 1e-12);
        assert_eq!(m.mean_reward, -0.25);
        assert_eq!(m.mean_reward_eeac, -0.5);
    }

    #[test]
    fn first_order_step_response_matches_closed_form() {
        // y = 1 − e^{−t/τ}: rise 10→90 % = τ ln 9, no overshoot, settling
        // into ±10 % at τ ln 10.
        let dt = 1e-4;
        let tau = 0.05;
        let mut trace = vec![([0.0; 3], [0.0; 3]); 10];
        for k in 0..20_000 {
            let t = (k + 1) as f64 * dt;
            trace.push(([2.0, 0.0, 0.0], [2.0 * (1.0 - (-t / tau).exp()), 0.0, 0.0]));
        }
        let r = step_responses(&trace, dt);
        assert_eq!(r.len(), 1);
        let r = r[0];
        assert_eq!(r.axis, 0);
        assert!((r.rise_time_s.expect("rises") - tau * 9f64.ln()).abs() < 2.0 * dt);
        assert_eq!(r.overshoot_pct, 0.0);
        // The trace samples y((j + 1)·dt): the first in-band sample is the
        // first after τ ln 10, at most one step later.
        let settle = r.settling_time_s.expect("settles");
        assert!(settle >= tau * 10f64.ln() && settle - tau * 10f64.ln() <= dt + 1e-12, "{settle}");
    }

    #[test]
    fn overshoot_and_never_settling_are_reported() {
        let mut trace = vec![([0.0; 3], [0.0; 3]); 5];
        trace.extend((0..100).map(|k| ([0.0, -1.0, 0.0], [0.0, if k % 2 == 0 { -1.5 } else { -0.5 }, 0.0])));
        let r = step_responses(&trace, 0.001);
        assert_eq!(r.len(), 1);
        assert!((r[0].overshoot_pct - 50.0).abs() < 1e-9);
        assert_eq!(r[0].settling_time_s, None);
    }
}
