//! The `[obs]` section: what the policy sees, and the layout of the
//! observation vector.
//!
//! The paper's observation (GymFC's `AttFC_GyroErr-MotorVel_M4`) is the
//! measured rate error (3 values, rad/s) and the rotor speeds divided by
//! ω_max (4 values). Three optional extensions may follow it, each off by
//! default (and off in the `paper` preset), in this order:
//!
//! | slice | present when | values |
//! |---|---|---|
//! | `0..3` | always | rate error `Ω* − Ω_gyro`, rad/s |
//! | `3..7` | always | rotor speed / ω_max |
//! | next 3 | `error_integral` | `∫(Ω* − Ω_gyro) dt` per axis, rad, clamped to ±`integral_limit_rad` (integrating only while the error is within ±`integral_band_rad_s`, if set) |
//! | next 4 | `previous_action` | the duty the policy asked for at the previous step, clipped to [0, 1] (0 at reset) |
//! | next 3 | `measured_rate` | the gyro's body rate `Ω_gyro`, rad/s (the same reading the rate error is taken from) |
//! | next 4 | `duty_residual` | per motor, the duty the rotor's last step implies minus the duty commanded for it, clipped to [0, 1] (0 at reset) |
//! | next `7·history` | `history > 0` | the paper's 7 values of the `history` previous steps, newest first (copies of the first observation at reset) |
//! | last 4 | `critic_actuator_noise` | the actuator noise applied at the last step, per motor (duty units; 0 without noise): **seen by the value net only** |
//!
//! The integral is the one piece of state a PID has and a memoryless policy
//! lacks: the paper's Ornstein–Uhlenbeck actuator noise is a slow bias on
//! every motor (time constant ≈ 0.67 s), which only an integral, or a
//! record of what was commanded against what the rotors did, lets a
//! controller see and reject. Its anti-windup is a clamp: the integral of
//! each axis stays inside ±`integral_limit_rad` (as the PID's integrator
//! clamp does), so a long saturated transient cannot wind it up beyond what
//! the policy has learned to read. A clamp also ends the integral's action
//! once it is reached: the input stops changing, and a policy can then hold
//! a steady offset that the integral no longer reports (experiments/README.md
//! §3.6). `integral_band_rad_s` adds the other common
//! anti-windup, conditional integration: an axis integrates only while its
//! error is inside the band, so large transients and noise bursts do not
//! wind it up and the clamp can be wider.
//!
//! `measured_rate` gives the policy the gyro reading itself, which the rate
//! error alone does not reveal: holding a rate on two axes at once takes a
//! steady torque `Ω × JΩ` (with Iris's inertia, 0.026 kg·m² · Ω_y · Ω_z on
//! roll: 0.65 N·m at 5 rad/s on pitch and yaw), which a policy that knows
//! `Ω` can supply directly instead of waiting for an integral to build it.
//! Measured, it did not help (experiments/README.md §3.3).
//!
//! `duty_residual` is an estimate of what the actuator did to the last
//! command. From the rotor speeds before and after a step and the motor's
//! two time constants, the first-order lag inverts exactly
//! ([`crate::dynamics::implied_duty`]) to the duty the rotor was actually
//! driven with; the residual is that minus the duty commanded. Without
//! actuator noise it is 0 (to rounding); with the paper's OU noise it is the
//! noise itself, clipped where `a + n` left [0, 1]. The noise changes slowly
//! (time constant ≈ 0.67 s), so last step's residual is a good guess of this
//! step's, and a policy can subtract it from its command instead of leaving
//! an integral to find the bias. A flight controller with ESC rotor-speed
//! telemetry computes the same number from its own commands.
//!
//! Everything the policy reads is what a flight controller itself has
//! (gyro, its own ESC commands, ESC rotor-speed telemetry, its own
//! memory); none of it reads the actuator noise from the simulator
//! (`duty_residual` infers its effect from those). A caller that runs an exported policy keeps the
//! same state: the integral, the last command and the last `history` frames.
//!
//! # Critic-only inputs
//!
//! `critic_actuator_noise` appends the Ornstein–Uhlenbeck state itself, for
//! the **value net only** (an asymmetric actor–critic: the critic is used
//! in training alone, so it may see what the simulator knows). The
//! paper's noise is a slow bias of stationary std 0.55 on every duty, so
//! most of the return's spread across episodes is the noise's draw; a critic
//! that knows the draw predicts returns better and gives the policy
//! advantages with less of that spread. The policy network keeps the full
//! input width, so every layout, transport and checkpoint stays as it is,
//! but its weights on these inputs are zero at initialisation and are held
//! at zero by the learner (their gradient is masked and the parameters
//! projected after every step): the policy computes exactly what a network
//! without those inputs computes, whatever values they carry.
//! [`ObsConfig::policy_inputs`] is the range the policy reads.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::validate::{Validate, check_positive, join};

/// Values of the paper's observation: rate error (3) and rotor speeds (4).
pub const BASE_OBS_DIM: usize = 7;

/// Most past frames `history` may ask for.
pub const MAX_HISTORY: usize = 4;

/// Critic-only values `critic_actuator_noise` appends: one per motor.
pub const CRITIC_NOISE_DIM: usize = 4;

/// Number of fixed-width extensions (integral, previous action, measured
/// rate, duty residual).
const FIXED_EXTENSIONS: usize = 4;

/// Longest observation any configuration can give:
/// 7 + 3 (integral) + 4 (previous action) + 3 (measured rate) + 4 (duty
/// residual) + 7 · [`MAX_HISTORY`] + 4 (critic-only noise state).
pub const MAX_OBS_DIM: usize = BASE_OBS_DIM + 3 + 4 + 3 + 4 + BASE_OBS_DIM * MAX_HISTORY + CRITIC_NOISE_DIM;

/// The `[obs]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObsConfig {
    /// Append the integral of the measured rate error (3 values, rad).
    pub error_integral: bool,
    /// Anti-windup: each axis of the integral is clamped to ± this, rad.
    pub integral_limit_rad: f64,
    /// Conditional integration, a second anti-windup: an axis integrates
    /// only while its measured rate error is within ± this, rad/s (`None`:
    /// always).
    pub integral_band_rad_s: Option<f64>,
    /// Append the previous commanded duty (4 values).
    pub previous_action: bool,
    /// Append the measured body rate (3 values, rad/s).
    pub measured_rate: bool,
    /// Append the duty residual of the last step (4 values).
    pub duty_residual: bool,
    /// Append the paper's 7 values of this many previous steps.
    pub history: usize,
    /// Append the actuator noise state (4 values) for the value net only;
    /// the policy's weights on it are held at zero (module docs).
    pub critic_actuator_noise: bool,
}

impl Default for ObsConfig {
    fn default() -> Self {
        ObsConfig {
            error_integral: false,
            integral_limit_rad: 0.5,
            integral_band_rad_s: None,
            previous_action: false,
            measured_rate: false,
            duty_residual: false,
            history: 0,
            critic_actuator_noise: false,
        }
    }
}

impl ObsConfig {
    /// Length of the observation vector.
    pub fn dim(&self) -> usize {
        self.start_of(FIXED_EXTENSIONS) + BASE_OBS_DIM * self.history + self.critic_dim()
    }

    /// The fixed-width extensions in their order in the vector — the
    /// integral, the previous action, the measured rate, the duty residual
    /// — each as whether it is on and its width.
    fn fixed_extensions(&self) -> [(bool, usize); FIXED_EXTENSIONS] {
        [(self.error_integral, 3), (self.previous_action, 4), (self.measured_rate, 3), (self.duty_residual, 4)]
    }

    /// Where the `k`-th fixed-width extension starts (or would start): after
    /// the paper's 7 values and the extensions before it that are on.
    fn start_of(&self, k: usize) -> usize {
        BASE_OBS_DIM + self.fixed_extensions()[..k].iter().filter(|(on, _)| *on).map(|(_, w)| w).sum::<usize>()
    }

    /// Offset of the `k`-th fixed-width extension, if it is on.
    fn offset_of(&self, k: usize) -> Option<usize> {
        self.fixed_extensions()[k].0.then(|| self.start_of(k))
    }

    /// Number of critic-only values at the end of the vector.
    pub fn critic_dim(&self) -> usize {
        if self.critic_actuator_noise { CRITIC_NOISE_DIM } else { 0 }
    }

    /// The inputs the policy reads: all but the critic-only tail.
    pub fn policy_inputs(&self) -> std::ops::Range<usize> {
        0..self.dim() - self.critic_dim()
    }

    /// The critic-only inputs (empty unless `critic_actuator_noise`).
    pub fn critic_inputs(&self) -> std::ops::Range<usize> {
        self.dim() - self.critic_dim()..self.dim()
    }

    /// Offset of the integral in the vector, if present.
    pub fn integral_at(&self) -> Option<usize> {
        self.offset_of(0)
    }

    /// Offset of the previous action in the vector, if present.
    pub fn previous_action_at(&self) -> Option<usize> {
        self.offset_of(1)
    }

    /// Offset of the measured body rate in the vector, if present.
    pub fn measured_rate_at(&self) -> Option<usize> {
        self.offset_of(2)
    }

    /// Offset of the duty residual in the vector, if present.
    pub fn duty_residual_at(&self) -> Option<usize> {
        self.offset_of(3)
    }

    /// Offset of the history frames in the vector (meaningful when
    /// `history > 0`).
    pub fn history_at(&self) -> usize {
        self.policy_inputs().end - BASE_OBS_DIM * self.history
    }
}

impl Validate for ObsConfig {
    fn validate(&self, key: &str) -> Result<()> {
        check_positive(&join(key, "integral_limit_rad"), self.integral_limit_rad)?;
        if let Some(band) = self.integral_band_rad_s {
            check_positive(&join(key, "integral_band_rad_s"), band)?;
        }
        if self.history > MAX_HISTORY {
            return Err(Error::ConfigInvalid {
                key: join(key, "history"),
                reason: format!("at most {MAX_HISTORY} past steps, got {}", self.history),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_offsets_follow_the_documented_order() {
        let paper = ObsConfig::default();
        assert_eq!((paper.dim(), paper.integral_at(), paper.previous_action_at()), (7, None, None));
        let all = ObsConfig { error_integral: true, previous_action: true, history: 2, ..Default::default() };
        assert_eq!(all.dim(), 7 + 3 + 4 + 14);
        assert_eq!((all.integral_at(), all.previous_action_at(), all.history_at()), (Some(7), Some(10), 14));
        let rate = ObsConfig { error_integral: true, measured_rate: true, history: 1, ..Default::default() };
        assert_eq!((rate.dim(), rate.measured_rate_at(), rate.history_at()), (7 + 3 + 3 + 7, Some(10), 13));
        let all_four = ObsConfig { measured_rate: true, ..all.clone() };
        assert_eq!((all_four.measured_rate_at(), all_four.history_at(), all_four.dim()), (Some(14), 17, 31));
        assert_eq!(paper.measured_rate_at(), None);
        let residual = ObsConfig { error_integral: true, duty_residual: true, history: 1, ..Default::default() };
        assert_eq!((residual.dim(), residual.duty_residual_at(), residual.history_at()), (7 + 3 + 4 + 7, Some(10), 14));
        let all_five = ObsConfig { duty_residual: true, ..all_four.clone() };
        assert_eq!((all_five.duty_residual_at(), all_five.history_at(), all_five.dim()), (Some(17), 21, 35));
        assert_eq!(paper.duty_residual_at(), None);
        let prev_only = ObsConfig { previous_action: true, ..Default::default() };
        assert_eq!((prev_only.dim(), prev_only.previous_action_at()), (11, Some(7)));
        let most = ObsConfig {
            error_integral: true,
            previous_action: true,
            measured_rate: true,
            duty_residual: true,
            history: MAX_HISTORY,
            critic_actuator_noise: true,
            ..Default::default()
        };
        assert_eq!(most.dim(), MAX_OBS_DIM);
        assert_eq!((most.history_at(), most.policy_inputs(), most.critic_inputs()), (21, 0..49, 49..53));
        let critic = ObsConfig { critic_actuator_noise: true, ..Default::default() };
        assert_eq!((critic.dim(), critic.policy_inputs(), critic.critic_inputs()), (11, 0..7, 7..11));
        assert!(paper.critic_inputs().is_empty());
    }

    #[test]
    fn bad_values_are_named() {
        let err = ObsConfig { history: 9, ..Default::default() }.validate("obs").unwrap_err().to_string();
        assert!(err.contains("obs.history"), "{err}");
        let err = ObsConfig { integral_limit_rad: 0.0, ..Default::default() }.validate("obs").unwrap_err().to_string();
        assert!(err.contains("obs.integral_limit_rad"), "{err}");
    }
}
