//! The PID rate controller with a quad-X mixer: the baseline of the paper.
//!
//! Per axis, `u = P·e + I·∫e dt − D·dΩ/dt` on rates in deg/s (GymFC's gain
//! units), with the derivative taken on the measured rate rather than on the
//! error so that a step in the target gives no derivative kick (PX4 and
//! Betaflight do the same). The three axis commands are scaled into duty
//! (`output_scale`: GymFC's PWM convention of 1000 µs for the full duty range
//! gives 1/1000) and mixed around a base `throttle`:
//!
//! | motor | roll + (right) | pitch + (nose up) | yaw + (nose right) |
//! |---|---|---|---|
//! | 1 front-left  | + | + | + |
//! | 2 front-right | − | + | − |
//! | 3 rear-right  | − | − | + |
//! | 4 rear-left   | + | − | − |
//!
//! which is the paper's motor table read as a mixer. On saturation the mixer
//! gives up throttle and yaw before roll and pitch (see [`mix`]).
//! Anti-windup: each axis' integrator is clamped to `integral_limit` (in
//! duty), and while the mixer saturates (on any axis) or any axis command is
//! cut to its `command_limit`, every axis' integrator
//! keeps its old value whenever integrating would grow its magnitude
//! (conditional integration); shrinking it is always allowed. The output of
//! the saturated step itself uses the tentative integral.
//!
//! Presets: `gymfc`, GymFC's Iris gains, tuned for a different airframe and
//! too sluggish here; `iris`, retuned for this project's `iris` airframe by
//! `eeac tune-pid` (a coordinate search on the `step` suite, see
//! [`crate::eval::tune_pid`]).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::units::rad_s_to_deg_s;
use crate::validate::{Preset, Validate, check_non_negative, check_positive, check_range, join};

/// Mixer: duty change of each motor per unit command on each axis.
pub const MIXER: [[f64; 3]; 4] = [[1.0, 1.0, 1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0], [1.0, -1.0, -1.0]];

/// Gains and mixer settings of the PID baseline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Name shown in reports.
    pub name: String,
    /// Roll (P, I, D) on rates in deg/s.
    pub roll: [f64; 3],
    /// Pitch (P, I, D) on rates in deg/s.
    pub pitch: [f64; 3],
    /// Yaw (P, I, D) on rates in deg/s.
    pub yaw: [f64; 3],
    /// Duty per unit of PID output (1/1000: GymFC's µs convention).
    pub output_scale: f64,
    /// Base duty the mixer works around. There is no gravity in rig mode,
    /// so this only sets the operating point of the rotors: at 0.5 each
    /// motor can move the same duty up as down.
    pub throttle: f64,
    /// Largest magnitude of an axis' integral term, in duty.
    pub integral_limit: f64,
    /// Largest magnitude of each axis' command (roll, pitch, yaw), in duty,
    /// before the mixer: Betaflight's `pidsum_limit`. Absent (the default,
    /// and both presets): no limit but the mixer's. With high P gains it
    /// turns the proportional term into a bounded slew that ends in a
    /// linear approach, which reaches a new rate sooner for the same
    /// largest rotor swing (experiments/README.md §4.10). A step with any
    /// axis cut counts as saturated for the anti-windup, which then holds
    /// every axis' integrator from growing, as mixer saturation does
    /// (Betaflight's limit leaves its I-term alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_limit: Option<[f64; 3]>,
}

impl PidGains {
    /// GymFC's Iris baseline gains (GymFC `examples/controllers`: roll
    /// (2, 10, 0.005), pitch (10, 10, 0.005), yaw (4, 50, 0)).
    pub fn gymfc() -> PidGains {
        PidGains {
            name: "gymfc".into(),
            roll: [2.0, 10.0, 0.005],
            pitch: [10.0, 10.0, 0.005],
            yaw: [4.0, 50.0, 0.0],
            output_scale: 1.0e-3,
            throttle: 0.5,
            integral_limit: 0.3,
            command_limit: None,
        }
    }

    /// Gains retuned for the `iris` airframe: the output of
    /// `eeac tune-pid --start gymfc --episodes 16 --seed 1 --rounds 3`
    /// (coordinate search on the `step` suite without actuator noise; mean
    /// MAE 0.597 → 0.461 rad/s on its 16 tuning episodes). Roll and pitch
    /// gained P and a much larger I (the rig has no gravity, so the
    /// integrator is what holds a rate against the thrust asymmetry of the
    /// uneven arms) and D for damping; yaw runs at its authority limit
    /// (~15 rad/s²) either way.
    pub fn iris() -> PidGains {
        PidGains {
            name: "iris".into(),
            roll: [15.1875, 384.433594, 0.648732],
            pitch: [15.0, 384.433594, 0.648732],
            yaw: [45.5625, 50.0, 0.34599],
            output_scale: 1.0e-3,
            throttle: 0.5,
            integral_limit: 0.3,
            command_limit: None,
        }
    }

    /// Per axis, the bound of the integral of the error, deg:
    /// `integral_limit / (I · output_scale)`, so that the integral term
    /// stays within `integral_limit` of duty; infinite on an axis with no I,
    /// whose integral is not clamped.
    pub fn integral_bound_deg(&self) -> [f64; 3] {
        std::array::from_fn(|a| {
            let i = self.axis(a)[1];
            if i > 0.0 { self.integral_limit / (i * self.output_scale) } else { f64::INFINITY }
        })
    }

    /// Gains of axis `a` (0 roll, 1 pitch, 2 yaw).
    pub fn axis(&self, a: usize) -> [f64; 3] {
        [self.roll, self.pitch, self.yaw][a]
    }

    /// Mutable gains of axis `a`.
    pub fn axis_mut(&mut self, a: usize) -> &mut [f64; 3] {
        match a {
            0 => &mut self.roll,
            1 => &mut self.pitch,
            _ => &mut self.yaw,
        }
    }
}

impl Default for PidGains {
    fn default() -> Self {
        PidGains::iris()
    }
}

impl Preset for PidGains {
    const KIND: &'static str = "pid";

    fn names() -> Vec<&'static str> {
        vec!["iris", "gymfc"]
    }

    fn preset(name: &str) -> Result<Self> {
        match name {
            "iris" => Ok(PidGains::iris()),
            "gymfc" => Ok(PidGains::gymfc()),
            _ => Err(Error::UnknownPreset { kind: Self::KIND, name: name.into(), known: Self::names().join(", ") }),
        }
    }
}

impl Validate for PidGains {
    fn validate(&self, key: &str) -> Result<()> {
        for (axis, gains) in [("roll", self.roll), ("pitch", self.pitch), ("yaw", self.yaw)] {
            for (term, g) in ["P", "I", "D"].iter().zip(gains) {
                check_non_negative(&format!("{}[{term}]", join(key, axis)), g)?;
            }
        }
        check_positive(&join(key, "output_scale"), self.output_scale)?;
        if let Some(limits) = self.command_limit {
            for (axis, l) in ["roll", "pitch", "yaw"].iter().zip(limits) {
                check_positive(&format!("{}[{axis}]", join(key, "command_limit")), l)?;
            }
        }
        check_range(&join(key, "throttle"), self.throttle, 0.0, 1.0)?;
        check_non_negative(&join(key, "integral_limit"), self.integral_limit)
    }
}

/// A PID the policy's action is added to (`[residual]`, off by default):
/// with it on, every step's duty is this PID's mixed output for the
/// observed rate error plus the policy's action, clipped to [0, 1], so the
/// policy learns a correction to a working controller rather than a
/// controller from nothing. The PID keeps its own integrator and derivative
/// memory per environment and starts each episode afresh, as the baseline
/// does; its anti-windup sees only its own mixer's saturation and its own
/// command limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResidualConfig {
    /// Whether the duty is the PID's plus the policy's action.
    pub enabled: bool,
    /// The PID's gains, a preset name (`iris`, `gymfc`) or a full table.
    #[serde(deserialize_with = "crate::validate::preset_or_table")]
    pub gains: PidGains,
    /// Base duty the PID mixes around, in place of its gains' own
    /// `throttle`.
    pub throttle: f64,
}

impl Default for ResidualConfig {
    fn default() -> Self {
        ResidualConfig { enabled: false, gains: PidGains::iris(), throttle: PidGains::iris().throttle }
    }
}

impl ResidualConfig {
    /// The configuration with the residual off, whatever else it says:
    /// what classical controllers are evaluated with.
    pub fn off() -> ResidualConfig {
        ResidualConfig::default()
    }

    /// The PID's gains with [`ResidualConfig::throttle`] in place, if on.
    pub fn pid(&self) -> Option<PidGains> {
        self.enabled.then(|| PidGains { throttle: self.throttle, ..self.gains.clone() })
    }
}

impl Validate for ResidualConfig {
    fn validate(&self, key: &str) -> Result<()> {
        self.gains.validate(&join(key, "gains"))?;
        check_range(&join(key, "throttle"), self.throttle, 0.0, 1.0)
    }
}

/// Mixes axis commands (duty) around `throttle` into four motor duties in
/// [0, 1]. Returns the duties and whether the commands had to be cut or the
/// throttle moved (saturation).
///
/// Saturation is resolved in the order a flight controller would (PX4's
/// multirotor mixer gives up yaw first; Betaflight's airmode gives up
/// throttle): roll and pitch commands that alone span more than the duty
/// range are scaled down together, keeping their ratio, and yaw is dropped;
/// otherwise yaw is scaled down until the motors' spread fits (found by
/// bisection: the spread is convex in the yaw scale); finally the whole set
/// is shifted into [0, 1], moving the throttle as little as possible.
pub fn mix(throttle: f64, axis: [f64; 3]) -> ([f64; 4], bool) {
    let part = |roll_pitch_scale: f64, yaw_scale: f64| -> [f64; 4] {
        std::array::from_fn(|i| {
            roll_pitch_scale * (MIXER[i][0] * axis[0] + MIXER[i][1] * axis[1]) + yaw_scale * MIXER[i][2] * axis[2]
        })
    };
    let spread = |d: &[f64; 4]| {
        let hi = d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lo = d.iter().copied().fold(f64::INFINITY, f64::min);
        (lo, hi, hi - lo)
    };
    let mut saturated = false;
    let mut delta = part(1.0, 1.0);
    if spread(&delta).2 > 1.0 {
        saturated = true;
        let roll_pitch = part(1.0, 0.0);
        let rp_spread = spread(&roll_pitch).2;
        if rp_spread >= 1.0 {
            delta = part(1.0 / rp_spread, 0.0);
        } else {
            let (mut ok, mut too_much) = (0.0, 1.0);
            for _ in 0..40 {
                let k = 0.5 * (ok + too_much);
                if spread(&part(1.0, k)).2 <= 1.0 { ok = k } else { too_much = k }
            }
            delta = part(1.0, ok);
        }
    }
    let (lo, hi, _) = spread(&delta);
    let shift = if throttle + lo < 0.0 {
        -(throttle + lo)
    } else if throttle + hi > 1.0 {
        1.0 - (throttle + hi)
    } else {
        0.0
    };
    if shift != 0.0 {
        saturated = true;
    }
    (delta.map(|d| (throttle + shift + d).clamp(0.0, 1.0)), saturated)
}

/// What one [`PidController::update`] did besides giving its duties: the
/// events its anti-windup reacts to, and what it did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PidStep {
    /// Whether a command limit cut at least one axis' command.
    pub limited: bool,
    /// Whether the step counted as saturated: the mixer saturated or a
    /// command was cut.
    pub saturated: bool,
    /// Per axis, whether the integrator kept its old value (saturated, and
    /// integrating would have grown its magnitude).
    pub held: [bool; 3],
}

/// A running PID controller.
#[derive(Clone, Debug)]
pub struct PidController {
    /// Gains and mixer settings.
    gains: PidGains,
    /// Control step, s.
    dt_s: f64,
    /// Integral of the error, deg, per axis.
    integral_deg: [f64; 3],
    /// Measured rate of the previous step, deg/s (`None` right after reset,
    /// when no derivative exists yet).
    prev_measured_deg_s: Option<[f64; 3]>,
    /// What the last update did (all false after reset).
    last_step: PidStep,
}

impl PidController {
    /// A controller with `gains` running every `dt_s` seconds.
    pub fn new(gains: PidGains, dt_s: f64) -> PidController {
        PidController { gains, dt_s, integral_deg: [0.0; 3], prev_measured_deg_s: None, last_step: PidStep::default() }
    }

    /// The gains in use.
    pub fn gains(&self) -> &PidGains {
        &self.gains
    }

    /// Clears the integrator and the derivative memory (a new episode).
    pub fn reset(&mut self) {
        self.integral_deg = [0.0; 3];
        self.prev_measured_deg_s = None;
        self.last_step = PidStep::default();
    }

    /// What the last [`PidController::update`] did: whether a command was
    /// cut, whether the step counted as saturated, and which integrators
    /// were held.
    pub fn last_step(&self) -> PidStep {
        self.last_step
    }

    /// Motor duties for a rate error `target − measured` and the measured
    /// rate, both rad/s.
    pub fn update(&mut self, error_rad_s: [f64; 3], measured_rad_s: [f64; 3]) -> [f64; 4] {
        let e = error_rad_s.map(rad_s_to_deg_s);
        let m = measured_rad_s.map(rad_s_to_deg_s);
        let rate_of_change = match self.prev_measured_deg_s {
            Some(prev) => std::array::from_fn(|a| (m[a] - prev[a]) / self.dt_s),
            None => [0.0; 3],
        };
        self.prev_measured_deg_s = Some(m);
        let scale = self.gains.output_scale;
        let bound = self.gains.integral_bound_deg();
        let mut candidate = self.integral_deg;
        let mut axis = [0.0; 3];
        for a in 0..3 {
            let [p, i, d] = self.gains.axis(a);
            // An axis with no I has an infinite bound: no clamp.
            candidate[a] = (candidate[a] + e[a] * self.dt_s).clamp(-bound[a], bound[a]);
            axis[a] = (p * e[a] + i * candidate[a] - d * rate_of_change[a]) * scale;
        }
        let mut limited = false;
        if let Some(limits) = self.gains.command_limit {
            for a in 0..3 {
                if axis[a].abs() > limits[a] {
                    axis[a] = axis[a].clamp(-limits[a], limits[a]);
                    limited = true;
                }
            }
        }
        let (duty, mixer_saturated) = mix(self.gains.throttle, axis);
        let saturated = mixer_saturated || limited;
        let mut held = [false; 3];
        for a in 0..3 {
            // Conditional integration: keep the new integral unless the mixer
            // saturated or a command was cut, and the integral grew in
            // magnitude.
            let grew = candidate[a].abs() > self.integral_deg[a].abs();
            held[a] = saturated && grew;
            if !held[a] {
                self.integral_deg[a] = candidate[a];
            }
        }
        self.last_step = PidStep { limited, saturated, held };
        duty
    }

    /// [`PidController::update`] on an observation whose first three
    /// values are the rate error (rad/s), with the target in force: the
    /// measured rate is `target − error`. The duties are rounded to `f32`,
    /// the width of a controller's action. The PID baseline acts through
    /// this, and so does the environment's `[residual]` PID.
    pub fn update_from_observation(&mut self, obs: &[f32], target_rad_s: [f64; 3]) -> [f32; 4] {
        let error = [f64::from(obs[0]), f64::from(obs[1]), f64::from(obs[2])];
        let measured = std::array::from_fn(|a| target_rad_s[a] - error[a]);
        self.update(error, measured).map(|d| d as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mixer_columns_are_the_paper_table() {
        // Roll right: 1,4 up, 2,3 down; pitch up: 1,2 up, 3,4 down;
        // yaw right: 1,3 up, 2,4 down.
        let (roll, _) = mix(0.5, [0.1, 0.0, 0.0]);
        assert_eq!(roll.map(|d| (d - 0.5).signum()), [1.0, -1.0, -1.0, 1.0]);
        let (pitch, _) = mix(0.5, [0.0, 0.1, 0.0]);
        assert_eq!(pitch.map(|d| (d - 0.5).signum()), [1.0, 1.0, -1.0, -1.0]);
        let (yaw, _) = mix(0.5, [0.0, 0.0, 0.1]);
        assert_eq!(yaw.map(|d| (d - 0.5).signum()), [1.0, -1.0, 1.0, -1.0]);
    }

    #[test]
    fn airmode_keeps_ratio_and_range() {
        let (d, sat) = mix(0.5, [0.2, 0.0, 0.0]);
        assert!(!sat);
        assert_eq!(d, [0.7, 0.3, 0.3, 0.7]);
        // Roll and pitch spanning 2.0 are halved together, then centred.
        let (d, sat) = mix(0.5, [1.0, 0.0, 0.0]);
        assert!(sat);
        assert_eq!(d, [1.0, 0.0, 0.0, 1.0]);
        let (d, _) = mix(0.5, [0.6, 0.4, 0.3]);
        assert!((d[0] - 1.0).abs() < 1e-12 && (d[2] - 0.0).abs() < 1e-12, "{d:?}");
        // Yaw gives way first: roll fits alone, so it is kept whole and the
        // yaw command is cut until the spread is exactly the duty range.
        let (d, sat) = mix(0.5, [0.3, 0.0, 0.4]);
        assert!(sat);
        let roll = (d[0] + d[3] - d[1] - d[2]) / 4.0;
        let yaw = (d[0] + d[2] - d[1] - d[3]) / 4.0;
        assert!((roll - 0.3).abs() < 1e-9, "{d:?}");
        assert!(yaw > 0.0 && yaw < 0.4, "{d:?}");
        let spread = d.iter().copied().fold(0.0, f64::max) - d.iter().copied().fold(1.0, f64::min);
        assert!((spread - 1.0).abs() < 1e-9, "{d:?}");
        // A command that fits in span but not at this throttle is shifted.
        let (d, sat) = mix(0.9, [0.2, 0.0, 0.0]);
        assert!(sat);
        assert!((d[0] - 1.0).abs() < 1e-12 && (d[1] - 0.6).abs() < 1e-12);
        for v in mix(0.0, [5.0, -3.0, 2.0]).0 {
            assert!((0.0..=1.0).contains(&v));
        }
    }

    #[test]
    fn proportional_response_matches_hand_computation() {
        let gains = PidGains { roll: [2.0, 0.0, 0.0], pitch: [0.0; 3], yaw: [0.0; 3], ..PidGains::gymfc() };
        let mut pid = PidController::new(gains, 0.001);
        // 10 deg/s roll error → 20 µs → 0.02 duty on motors 1, 4.
        let duty = pid.update([10f64.to_radians(), 0.0, 0.0], [0.0; 3]);
        for (got, want) in duty.iter().zip([0.52, 0.48, 0.48, 0.52]) {
            assert!((got - want).abs() < 1e-12, "{duty:?}");
        }
    }

    #[test]
    fn integral_accumulates_and_is_clamped() {
        let gains = PidGains {
            roll: [0.0, 10.0, 0.0],
            pitch: [0.0; 3],
            yaw: [0.0; 3],
            integral_limit: 0.05,
            ..PidGains::gymfc()
        };
        let mut pid = PidController::new(gains, 0.001);
        let err = [100f64.to_radians(), 0.0, 0.0];
        let first = pid.update(err, [0.0; 3]);
        // ∫e = 100 deg/s · 1 ms = 0.1 deg → 1 µs → 0.001 duty.
        assert!((first[0] - 0.501).abs() < 1e-12, "{first:?}");
        let mut last = first;
        for _ in 0..10_000 {
            last = pid.update(err, [0.0; 3]);
        }
        assert!((last[0] - 0.55).abs() < 1e-12, "clamped at the limit: {last:?}");
    }

    #[test]
    fn derivative_acts_on_measurement_not_on_target_steps() {
        let gains = PidGains { roll: [0.0, 0.0, 0.01], pitch: [0.0; 3], yaw: [0.0; 3], ..PidGains::gymfc() };
        let mut pid = PidController::new(gains, 0.001);
        pid.update([0.0; 3], [0.0; 3]);
        // The target jumps, the rate does not: no derivative action.
        let duty = pid.update([1.0, 0.0, 0.0], [0.0; 3]);
        assert_eq!(duty, [0.5; 4]);
        // The measured roll rate rises by 1 deg/s in 1 ms: −D·1000 deg/s².
        let duty = pid.update([1.0, 0.0, 0.0], [1f64.to_radians(), 0.0, 0.0]);
        assert!((duty[0] - (0.5 - 0.01 * 1000.0 * 1e-3)).abs() < 1e-9, "{duty:?}");
    }

    #[test]
    fn a_command_limit_bounds_each_axis_before_the_mixer_and_freezes_the_integrator() {
        let gains = PidGains {
            roll: [50.0, 10.0, 0.0],
            pitch: [0.0; 3],
            yaw: [4.0, 0.0, 0.0],
            command_limit: Some([0.1, 1.0, 0.02]),
            ..PidGains::gymfc()
        };
        let mut pid = PidController::new(gains.clone(), 0.001);
        // 20 deg/s on roll: P alone asks 50·20 µs = 1.0 duty, cut to 0.1;
        // 10 deg/s on yaw asks 0.04, cut to 0.02. Neither cut saturates the
        // mixer, so the duties are the limits mixed by hand.
        let e = [20f64.to_radians(), 0.0, 10f64.to_radians()];
        let duty = pid.update(e, [0.0; 3]);
        let want = [0.5 + 0.1 + 0.02, 0.5 - 0.1 - 0.02, 0.5 - 0.1 + 0.02, 0.5 + 0.1 - 0.02];
        for (got, want) in duty.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{duty:?}");
        }
        // A cut step counts as saturated: the integrator does not grow.
        for _ in 0..100 {
            pid.update(e, [0.0; 3]);
        }
        assert_eq!(pid.integral_deg, [0.0; 3]);
        // The step says so: cut, saturated, roll's integrator held (yaw has
        // no I, so its integral grows, but it is held with every axis).
        assert_eq!(pid.last_step(), PidStep { limited: true, saturated: true, held: [true, false, true] });
        // A limit no command reaches changes nothing, bit for bit.
        let loose = PidGains { command_limit: Some([10.0; 3]), ..gains.clone() };
        let free = PidGains { command_limit: None, ..gains };
        let (mut a, mut b) = (PidController::new(loose, 0.001), PidController::new(free, 0.001));
        for k in 0..200 {
            let e = [(k as f64 * 0.01).sin() * 0.3, 0.1, -0.2];
            assert_eq!(a.update(e, [0.05; 3]), b.update(e, [0.05; 3]));
        }
    }

    #[test]
    fn a_command_limit_is_read_from_a_table_and_a_bad_one_is_refused_naming_it() {
        let table = "name = \"limited\"\nroll = [60.0, 2000.0, 1.0]\npitch = [100.0, 1600.0, 2.0]\n\
                     yaw = [45.0, 0.05, 1.5]\noutput_scale = 0.001\nthrottle = 0.3\nintegral_limit = 30.0\n\
                     command_limit = [0.25, 0.25, 0.75]\n";
        let gains: PidGains = toml::from_str(table).expect("a table with a limit");
        assert_eq!(gains.command_limit, Some([0.25, 0.25, 0.75]));
        assert!(gains.validate("pid").is_ok());
        // Absent: none, and the presets have none.
        assert_eq!(PidGains::iris().command_limit, None);
        for bad in [-0.1, 0.0, f64::NAN] {
            let g = PidGains { command_limit: Some([0.25, bad, 0.75]), ..gains.clone() };
            let err = g.validate("pid").expect_err("a limit that is not positive");
            assert!(err.to_string().contains("pid.command_limit[pitch]"), "{err}");
        }
    }

    #[test]
    fn integrator_freezes_while_saturated() {
        let gains = PidGains { roll: [10.0, 10.0, 0.0], pitch: [0.0; 3], yaw: [0.0; 3], ..PidGains::gymfc() };
        let mut pid = PidController::new(gains, 0.001);
        // A huge error saturates the mixer: the integral must not grow.
        for _ in 0..100 {
            pid.update([10.0, 0.0, 0.0], [0.0; 3]);
        }
        assert_eq!(pid.integral_deg, [0.0; 3]);
        assert_eq!(pid.last_step(), PidStep { limited: false, saturated: true, held: [true, false, false] });
        pid.reset();
        assert_eq!(pid.last_step(), PidStep::default());
    }
}
