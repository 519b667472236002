//! Rewards (docs/reference/simulator.md §4).
//!
//! * `eeac` — the paper's algorithm 1, lines 12–17:
//!   `r = −(α·Δω + ΔΩ)` with `Δω = mean_i |ω'_i − ω_i| / ω_max` (rotor speed
//!   change over the step, as a fraction of the top speed) and
//!   `ΔΩ = sqrt(mean_a (Ω*_a − Ω_a)²) / Ω_scale` (RMS rate error as a
//!   fraction of the target bound `Ω_scale = max_a target_limit_rad_s[a]`,
//!   2π rad/s by default). The paper gives neither units nor α; this choice
//!   makes both terms dimensionless and of order one at their worst (a full
//!   rotor slew moves ~8 % of ω_max in one 1 ms step; an error of the whole
//!   target range gives 1), so α reads as "how many units of rate error one
//!   unit of rotor slew costs".
//! * `gymfc` — GymFC's default PPO reward:
//!   `r = −clip((|e_r| + |e_p| + |e_y|) / (3·2π), 0, 1)`.
//!
//! Both use the true body rates, not the gyro measurement: the reward scores
//! what the airframe did; the observation carries what the sensor saw.
//!
//! Optionally, either reward is charged for the rotors' shaft power:
//! `r −= β·mean_i (ω'_i/ω_max)³` (`reward.power_weight` = β, 0 by default
//! and in every preset). A rotor's drag torque grows with ω² and its shaft
//! power with ω³, so the term is the shaft power as a fraction of all four
//! rotors at full speed. It is not in the paper: neither of its terms
//! charges the rotors' common speed, which makes no torque in rig mode and
//! sets most of the energy (experiments/README.md §3.2), and this term is the
//! measured answer to what charging it does.
//!
//! Optionally too, either reward is charged for the rotors' speed change:
//! `r −= w·Δω` with the `eeac` reward's own `Δω` (`reward.rotor_change_weight`
//! = w, 0 by default and in every preset). On the `gymfc` reward it adds the
//! paper's rotor-change term to GymFC's error; on the `eeac` reward it adds
//! to α (the reward is then `−((α + w)·Δω + ΔΩ)`).
//!
//! And either reward may be charged for slowing rotors only:
//! `r −= d·mean_i max(0, ω_i − ω'_i) / ω_max` (`reward.spin_down_weight` =
//! d, 0 by default and in every preset). Over an episode the slowing sums
//! to half of the rotors' travel less half their net gain of speed, so the
//! spin-up from rest is free and a rotor stopped after a manoeuvre pays for
//! its whole spin-down (experiments/README.md §4.5).
//!
//! And the policy may be charged for changing its own command:
//! `r −= c·mean_i |clip(μ_i) − clip(μ'_i)|`, with `μ` and `μ'` the policy's
//! mean duties (its deterministic command, clipped to [0, 1]) at the step
//! before and at this one (`reward.command_change_weight` = c, 0 by
//! default and in every preset). The rotor charges are paid on the rotors'
//! actual travel, most of which, during training, is the exploration's own
//! jitter; a command clipped at a bound does not jitter, so those charges
//! drive the commands to the bounds (experiments/README.md §4.5). This one
//! is paid on the mean, which the noise does not move. It depends on the
//! policy, not on the airframe: the actors add it to the rewards of their
//! chunks from the second step of each episode on (`actor::rollout`), and
//! `eeac eval`, which scores the airframe, leaves it out.
//!
//! The three change charges (rotor change, spin-down, command change) may
//! start part-way through training: `reward.change_charges_from_step` = S
//! (0 by default) leaves them out of every rollout of a policy trained on
//! fewer than S steps, so a policy first learns to track and then to spare
//! its rotors. The actors decide by the policy version they act with
//! ([`RewardConfig::change_charges_from_version`]).

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::validate::{Validate, check_non_negative, join};

/// Which reward the environment returns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardKind {
    /// The paper's energy-aware reward.
    #[default]
    Eeac,
    /// GymFC's error-only reward.
    Gymfc,
}

/// The `[reward]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// The reward the environment returns (metrics report both kinds).
    pub kind: RewardKind,
    /// Weight α of the rotor-speed-change term of the `eeac` reward.
    ///
    /// Default 10, from a sweep (5 M steps each, `eeac` preset, seed 1,
    /// evaluated on 50 `ep` episodes without actuator noise; experiments/README.md
    /// §3.14): α ≤ 3 changes nothing measurable, because one step's
    /// rotor change is ~1 % of ω_max while the rate error is ~10 % of its
    /// scale; α = 10 cuts shaft energy by 26 % (85.6 → 63.5 J per episode)
    /// for 4 % more MAE (0.748 → 0.776 rad/s); α = 30 costs 44 % MAE and
    /// α = 100 stops tracking.
    pub alpha: f64,
    /// Weight β of the optional shaft-power term `β·mean_i (ω_i/ω_max)³`,
    /// subtracted from the reward of either kind; 0 (off) by default.
    pub power_weight: f64,
    /// Weight w of the optional rotor-change term `w·Δω` (the `eeac`
    /// reward's `Δω`), subtracted from the reward of either kind; 0 (off)
    /// by default.
    pub rotor_change_weight: f64,
    /// Weight d of the optional spin-down term `d·mean_i max(0, ω_i − ω'_i)
    /// / ω_max`, subtracted from the reward of either kind; 0 (off) by
    /// default.
    pub spin_down_weight: f64,
    /// Weight c of the optional command-change term `c·mean_i |clip(μ_i) −
    /// clip(μ'_i)|` on the policy's mean actions of consecutive steps (its
    /// duties, or its corrections to a `[residual]` PID), which the actors
    /// subtract from the training reward of either kind; 0 (off) by
    /// default.
    pub command_change_weight: f64,
    /// The training step from which the rotor-change, spin-down and
    /// command-change charges act: rollouts of policies trained on fewer
    /// steps go without them. 0 (from the start) by default.
    pub change_charges_from_step: u64,
}

impl RewardConfig {
    /// The command-change charge of one environment's step:
    /// `c·mean_i |clip(μ_i) − clip(μ'_i)|` of the mean actions `before`
    /// and `after`, each clipped to the range in which it moves the duty:
    /// [0, 1] for a duty, and [−1, 1] for the correction of a residual
    /// policy (`residual = true`, `[residual]`), which is added to a PID's
    /// duty in [0, 1]. A residual policy pays for its own changes only, not
    /// for the PID's.
    pub fn command_change_charge(&self, before: &[f32], after: &[f32], residual: bool) -> f32 {
        let lo = if residual { -1.0 } else { 0.0 };
        let clip = |d: f32| d.clamp(lo, 1.0);
        let sum: f32 = before.iter().zip(after).map(|(&b, &a)| (clip(a) - clip(b)).abs()).sum();
        self.command_change_weight as f32 * sum / before.len().max(1) as f32
    }

    /// The first policy version whose rollouts carry the change charges,
    /// counting `steps_per_update` training steps per version (the
    /// configured batch, [`crate::Config::steps_per_update`]): version v
    /// has been trained on `v · steps_per_update` steps and its rollouts
    /// make steps from there on, so it is the first v with
    /// `v · steps_per_update ≥ change_charges_from_step`. Actors with
    /// another environment count, or async updates, make the learner's
    /// count per version differ from the configured batch.
    pub fn change_charges_from_version(&self, steps_per_update: u64) -> u64 {
        self.change_charges_from_step.div_ceil(steps_per_update.max(1))
    }
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            kind: RewardKind::Eeac,
            alpha: 10.0,
            power_weight: 0.0,
            rotor_change_weight: 0.0,
            spin_down_weight: 0.0,
            command_change_weight: 0.0,
            change_charges_from_step: 0,
        }
    }
}

impl Validate for RewardConfig {
    fn validate(&self, key: &str) -> Result<()> {
        check_non_negative(&join(key, "alpha"), self.alpha)?;
        check_non_negative(&join(key, "power_weight"), self.power_weight)?;
        check_non_negative(&join(key, "rotor_change_weight"), self.rotor_change_weight)?;
        check_non_negative(&join(key, "spin_down_weight"), self.spin_down_weight)?;
        check_non_negative(&join(key, "command_change_weight"), self.command_change_weight)
    }
}

/// The two terms of the `eeac` reward for one step, both dimensionless.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EeacTerms {
    /// `Δω`: mean absolute rotor speed change over the step / ω_max.
    pub rotor_change: f64,
    /// `ΔΩ`: RMS body-rate error / Ω_scale.
    pub rate_error: f64,
}

/// Computes the `eeac` reward terms from the rate error after the step
/// (`target − Ω`, rad/s), the rotor speeds before and after it (rad/s), and
/// the normalising scales.
#[inline]
pub fn eeac_terms(
    rate_error_rad_s: [f64; 3],
    rotor_before: &[f64; 4],
    rotor_after: &[f64; 4],
    omega_max: f64,
    rate_scale: f64,
) -> EeacTerms {
    let change: f64 = (0..4).map(|i| (rotor_after[i] - rotor_before[i]).abs()).sum::<f64>() / 4.0;
    let mse = rate_error_rad_s.iter().map(|e| e * e).sum::<f64>() / 3.0;
    EeacTerms { rotor_change: change / omega_max, rate_error: mse.sqrt() / rate_scale }
}

/// The `eeac` reward `−(α·Δω + ΔΩ)`.
#[inline]
pub fn eeac(terms: EeacTerms, alpha: f64) -> f64 {
    -(alpha * terms.rotor_change + terms.rate_error)
}

/// The mean slowing of the rotors over a step as a fraction of the top
/// speed, `mean_i max(0, ω_i − ω'_i) / ω_max`, from the speeds before and
/// after it (rad/s).
#[inline]
pub fn spin_down(rotor_before: &[f64; 4], rotor_after: &[f64; 4], omega_max: f64) -> f64 {
    (0..4).map(|i| (rotor_before[i] - rotor_after[i]).max(0.0)).sum::<f64>() / 4.0 / omega_max
}

/// The shaft-power fraction `mean_i (ω_i/ω_max)³` of the rotor speeds
/// `rotor` (rad/s): 1 with every rotor at full speed.
#[inline]
pub fn power_fraction(rotor: &[f64; 4], omega_max: f64) -> f64 {
    rotor.iter().map(|w| (w / omega_max).powi(3)).sum::<f64>() / 4.0
}

/// GymFC's reward `−clip(Σ|e| / (3·2π), 0, 1)`.
#[inline]
pub fn gymfc(rate_error_rad_s: [f64; 3]) -> f64 {
    let sum: f64 = rate_error_rad_s.iter().map(|e| e.abs()).sum();
    -(sum / (3.0 * std::f64::consts::TAU)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_change_charge_is_the_mean_change_of_the_clipped_duties() {
        let r = RewardConfig { command_change_weight: 3.0, ..RewardConfig::default() };
        // Clipped: before [0.2, 0, 1, 0.9], after [0.6, 0.1, 0.7, 0.9];
        // changes 0.4 + 0.1 + 0.3 + 0 = 0.8, a mean of 0.2.
        let c = r.command_change_charge(&[0.2, -0.5, 1.3, 0.9], &[0.6, 0.1, 0.7, 0.9], false);
        assert!((c - 3.0 * 0.2).abs() < 1e-6, "{c}");
        // Past a bound a command moves nothing.
        assert_eq!(r.command_change_charge(&[-2.0, 1.5, 4.0, -0.1], &[-0.5, 9.0, 1.0, 0.0], false), 0.0);
        assert_eq!(RewardConfig::default().command_change_charge(&[0.0; 4], &[1.0; 4], false), 0.0);
        // A residual's correction moves the duty from −1 to 1: clipped to
        // before [0.2, −0.5, 1, 0.9], after [0.6, 0.1, 0.7, −1]; changes
        // 0.4 + 0.6 + 0.3 + 1.9 = 3.2, a mean of 0.8.
        let c = r.command_change_charge(&[0.2, -0.5, 1.3, 0.9], &[0.6, 0.1, 0.7, -4.0], true);
        assert!((c - 3.0 * 0.8).abs() < 1e-6, "{c}");
        assert_eq!(r.command_change_charge(&[-2.0, 1.5, 4.0, -1.1], &[-1.5, 9.0, 1.0, -1.0], true), 0.0);
    }

    #[test]
    fn change_charges_start_with_the_first_version_trained_on_enough_steps() {
        let at = |from: u64, per_update: u64| {
            RewardConfig { change_charges_from_step: from, ..RewardConfig::default() }
                .change_charges_from_version(per_update)
        };
        // From the start: every version, the initial one too.
        assert_eq!(at(0, 1000), 0);
        // Version v has trained on v · 1000 steps.
        assert_eq!(at(1, 1000), 1);
        assert_eq!(at(2000, 1000), 2);
        assert_eq!(at(2001, 1000), 3);
        assert_eq!(at(70_000_000, 20_000), 3500);
    }

    #[test]
    fn eeac_matches_algorithm_one_by_hand() {
        let before = [100.0, 200.0, 300.0, 400.0];
        let after = [110.0, 190.0, 300.0, 420.0];
        let t = eeac_terms([1.0, -2.0, 2.0], &before, &after, 1000.0, 2.0);
        // Δω = (10 + 10 + 0 + 20)/4 = 10 rad/s → 0.01; ΔΩ = sqrt(9/3) = √3 → /2.
        assert!((t.rotor_change - 0.01).abs() < 1e-15);
        assert!((t.rate_error - 3f64.sqrt() / 2.0).abs() < 1e-15);
        assert!((eeac(t, 5.0) - -(0.05 + 3f64.sqrt() / 2.0)).abs() < 1e-15);
    }

    #[test]
    fn perfect_tracking_without_motion_scores_zero() {
        let w = [500.0; 4];
        assert_eq!(eeac(eeac_terms([0.0; 3], &w, &w, 1100.0, 6.0), 3.0), 0.0);
        assert_eq!(gymfc([0.0; 3]), 0.0);
    }

    #[test]
    fn power_fraction_is_the_mean_cube_of_the_speed_fraction() {
        assert_eq!(power_fraction(&[1100.0; 4], 1100.0), 1.0);
        assert_eq!(power_fraction(&[0.0; 4], 1100.0), 0.0);
        // (0.5³ + 0.25³ + 0 + 1) / 4.
        let want = (0.125 + 0.015625 + 1.0) / 4.0;
        assert!((power_fraction(&[500.0, 250.0, 0.0, 1000.0], 1000.0) - want).abs() < 1e-15);
    }

    #[test]
    fn gymfc_clips_at_minus_one() {
        let tau = std::f64::consts::TAU;
        assert!((gymfc([tau, -tau, 0.0]) - -2.0 / 3.0).abs() < 1e-15);
        assert_eq!(gymfc([10.0 * tau, 0.0, 0.0]), -1.0);
    }
}
