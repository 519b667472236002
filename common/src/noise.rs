//! Noise processes: Ornstein–Uhlenbeck actuator noise and the gyro model.
//!
//! Both belong to the environment: the agent's log-probabilities are of the
//! action it chose, before the actuator noise is added.

use rand::RngExt;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::seed::Rng;
use crate::validate::{Preset, Validate, check_finite, check_non_negative, check_positive, join};

/// The `[actuator_noise]` section: Ornstein–Uhlenbeck noise added to each
/// motor's action, then clipped to [0, 1] (the paper's algorithm 1, line 7).
///
/// Discretisation, as in the OpenAI baselines `OrnsteinUhlenbeckActionNoise`
/// that the paper forked: `x ← x + θ(μ − x)·dt + σ·√dt·N(0, 1)` with its
/// `dt = 0.01`, one process per motor, reset to `μ` at every episode start
/// (baselines resets to 0; the same for the paper's μ = 0).
/// Note the stationary standard deviation is `σ/√(2θ)` ≈ 0.55 for the
/// paper's σ = 0.3, θ = 0.15, with a correlation time of `1/(θ·dt)` ≈ 667
/// steps: a slow drift of the same size as the action range.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorNoiseConfig {
    /// Whether the noise is added at all.
    pub enabled: bool,
    /// Long-run mean μ (paper: 0).
    pub mu: f64,
    /// Mean-reversion rate θ (paper: 0.15).
    pub theta: f64,
    /// Diffusion σ (paper: 0.3).
    pub sigma: f64,
    /// Time step of the discretisation (baselines: 0.01; not the physics step).
    pub dt: f64,
    /// Probability that an episode has the noise at all (1, the paper: every
    /// episode). Below 1, each episode draws at reset whether its motors get
    /// the process (unchanged θ, σ) or none, so a policy also meets the
    /// noise-free plant it is evaluated on; a deviation from the paper where
    /// a preset uses it.
    pub episode_probability: f64,
}

impl Default for ActuatorNoiseConfig {
    fn default() -> Self {
        ActuatorNoiseConfig { enabled: true, mu: 0.0, theta: 0.15, sigma: 0.3, dt: 0.01, episode_probability: 1.0 }
    }
}

impl Validate for ActuatorNoiseConfig {
    fn validate(&self, key: &str) -> Result<()> {
        check_finite(&join(key, "mu"), self.mu)?;
        check_non_negative(&join(key, "theta"), self.theta)?;
        check_non_negative(&join(key, "sigma"), self.sigma)?;
        check_positive(&join(key, "dt"), self.dt)?;
        crate::validate::check_range(&join(key, "episode_probability"), self.episode_probability, 0.0, 1.0)?;
        if self.theta * self.dt >= 1.0 {
            return Err(Error::ConfigInvalid {
                key: join(key, "theta"),
                reason: format!("theta * dt must be < 1 for a stable process, got {}", self.theta * self.dt),
            });
        }
        Ok(())
    }
}

impl ActuatorNoiseConfig {
    /// Switches the noise on or off for an evaluation: on means the process
    /// in every episode (`episode_probability` 1), whatever share of
    /// training episodes had it, so every controller meets the same noise.
    pub fn set_for_evaluation(&mut self, on: bool) {
        self.enabled = on;
        self.episode_probability = 1.0;
    }

    /// One OU update of `x` with a standard normal draw `n`.
    #[inline]
    pub fn advance(&self, x: f64, n: f64) -> f64 {
        x + self.theta * (self.mu - x) * self.dt + self.sigma * self.dt.sqrt() * n
    }
}

/// A gyro noise model (PX4 `gazebo_imu_plugin`): white noise, a bias that
/// follows a first-order Gauss–Markov random walk, and a turn-on bias drawn
/// once per episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroNoise {
    /// Name shown in reports.
    pub name: String,
    /// White-noise density, rad/s/√Hz.
    pub noise_density_rad_s_sqrt_hz: f64,
    /// Bias random-walk density, rad/s²/√Hz.
    pub bias_random_walk_rad_s2_sqrt_hz: f64,
    /// Bias correlation time, s.
    pub bias_correlation_time_s: f64,
    /// Standard deviation of the per-episode turn-on bias, rad/s.
    pub turn_on_bias_sigma_rad_s: f64,
}

impl GyroNoise {
    /// No noise: GymFC's IMU had none.
    pub fn none() -> GyroNoise {
        GyroNoise {
            name: "none".into(),
            noise_density_rad_s_sqrt_hz: 0.0,
            bias_random_walk_rad_s2_sqrt_hz: 0.0,
            bias_correlation_time_s: 1000.0,
            turn_on_bias_sigma_rad_s: 0.0,
        }
    }

    /// Analog Devices ADIS16448, PX4's default IMU model until 2025
    /// (PX4-SITL_gazebo `gazebo_imu_plugin.h`: kDefaultAdisGyroscope*).
    pub fn adis16448() -> GyroNoise {
        GyroNoise {
            name: "adis16448".into(),
            noise_density_rad_s_sqrt_hz: 2.0 * 35.0 / 3600.0 / 180.0 * std::f64::consts::PI,
            bias_random_walk_rad_s2_sqrt_hz: 2.0 * 4.0 / 3600.0 / 180.0 * std::f64::consts::PI,
            bias_correlation_time_s: 1.0e3,
            turn_on_bias_sigma_rad_s: 0.5 / 180.0 * std::f64::consts::PI,
        }
    }

    /// Whether the model adds anything at all.
    pub fn is_silent(&self) -> bool {
        self.noise_density_rad_s_sqrt_hz == 0.0
            && self.bias_random_walk_rad_s2_sqrt_hz == 0.0
            && self.turn_on_bias_sigma_rad_s == 0.0
    }

    /// Discrete-time constants for a step of `dt` seconds.
    pub fn discrete(&self, dt: f64) -> GyroDiscrete {
        let tau = self.bias_correlation_time_s;
        let sigma_b = self.bias_random_walk_rad_s2_sqrt_hz;
        GyroDiscrete {
            white_sigma_rad_s: self.noise_density_rad_s_sqrt_hz / dt.sqrt(),
            // Exact covariance of the Gauss–Markov bias after dt (Maybeck,
            // Stochastic Models, Estimation and Control, eq. 4-114), as PX4.
            bias_sigma_rad_s: (-sigma_b * sigma_b * tau / 2.0 * ((-2.0 * dt / tau).exp() - 1.0)).sqrt(),
            bias_decay: (-dt / tau).exp(),
            turn_on_sigma_rad_s: self.turn_on_bias_sigma_rad_s,
        }
    }
}

impl Preset for GyroNoise {
    const KIND: &'static str = "gyro";

    fn names() -> Vec<&'static str> {
        vec!["none", "adis16448"]
    }

    fn preset(name: &str) -> Result<Self> {
        match name {
            "none" => Ok(GyroNoise::none()),
            "adis16448" => Ok(GyroNoise::adis16448()),
            _ => Err(Error::UnknownPreset { kind: Self::KIND, name: name.into(), known: Self::names().join(", ") }),
        }
    }
}

impl Validate for GyroNoise {
    fn validate(&self, key: &str) -> Result<()> {
        check_non_negative(&join(key, "noise_density_rad_s_sqrt_hz"), self.noise_density_rad_s_sqrt_hz)?;
        check_non_negative(&join(key, "bias_random_walk_rad_s2_sqrt_hz"), self.bias_random_walk_rad_s2_sqrt_hz)?;
        check_positive(&join(key, "bias_correlation_time_s"), self.bias_correlation_time_s)?;
        check_non_negative(&join(key, "turn_on_bias_sigma_rad_s"), self.turn_on_bias_sigma_rad_s)
    }
}

/// Per-step constants of a [`GyroNoise`] at a fixed step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GyroDiscrete {
    /// Standard deviation of the white noise of one sample, rad/s.
    pub white_sigma_rad_s: f64,
    /// Standard deviation of the bias increment of one step, rad/s.
    pub bias_sigma_rad_s: f64,
    /// Bias decay factor of one step, `e^{−dt/τ}`.
    pub bias_decay: f64,
    /// Standard deviation of the turn-on bias, rad/s.
    pub turn_on_sigma_rad_s: f64,
}

impl GyroDiscrete {
    /// Advances the bias of one axis and returns the noise to add to the true
    /// rate of that axis (PX4 order: bias first, then white noise).
    #[inline]
    pub fn sample(&self, bias: &mut f64, turn_on: f64, rng: &mut Rng) -> f64 {
        let n_bias: f64 = rng.sample(StandardNormal);
        let n_white: f64 = rng.sample(StandardNormal);
        *bias = self.bias_decay * *bias + self.bias_sigma_rad_s * n_bias;
        *bias + self.white_sigma_rad_s * n_white + turn_on
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed;

    /// docs/reference/simulator.md §7, check 7: the white-noise std equals σ_n/√dt.
    #[test]
    fn gyro_white_noise_std_matches_density() {
        let g =
            GyroNoise { bias_random_walk_rad_s2_sqrt_hz: 0.0, turn_on_bias_sigma_rad_s: 0.0, ..GyroNoise::adis16448() };
        let d = g.discrete(0.001);
        let expected = 3.3937e-4 / 0.001f64.sqrt();
        assert!((d.white_sigma_rad_s - expected).abs() < 1e-3 * expected, "{}", d.white_sigma_rad_s);
        assert!((expected - 0.0107).abs() < 1e-4);
        let mut rng = seed::rng(3, &[]);
        let n = 200_000;
        let mut bias = 0.0;
        let samples: Vec<f64> = (0..n).map(|_| d.sample(&mut bias, 0.0, &mut rng)).collect();
        let mean = samples.iter().sum::<f64>() / n as f64;
        let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        // The sample std of n normals has relative standard error 1/√(2n)
        // ≈ 0.16 %; allow four of them.
        let rel = (var.sqrt() / expected - 1.0).abs();
        assert!(rel < 4.0 / (2.0 * n as f64).sqrt(), "relative error {rel}");
        assert!(mean.abs() < 4.0 * expected / (n as f64).sqrt(), "mean {mean}");
    }

    #[test]
    fn adis_preset_matches_spec_numbers() {
        let g = GyroNoise::adis16448();
        assert!((g.noise_density_rad_s_sqrt_hz - 3.3937e-4).abs() < 1e-8);
        assert!((g.bias_random_walk_rad_s2_sqrt_hz - 3.8785e-5).abs() < 1e-9);
        assert!((g.turn_on_bias_sigma_rad_s - 8.7e-3).abs() < 1e-4);
        assert_eq!(g.bias_correlation_time_s, 1000.0);
    }

    #[test]
    fn gyro_bias_discretisation_matches_continuous_variance() {
        // For dt ≪ τ the bias increment variance tends to σ_b²·dt.
        let d = GyroNoise::adis16448().discrete(0.001);
        let sigma_b = 3.8785e-5f64;
        assert!((d.bias_sigma_rad_s / (sigma_b * 0.001f64.sqrt()) - 1.0).abs() < 1e-5);
        assert!((d.bias_decay - (-1e-6f64).exp()).abs() < 1e-15);
    }

    #[test]
    fn ou_update_matches_formula_and_stationary_variance() {
        let ou = ActuatorNoiseConfig::default();
        let x = ou.advance(0.2, 1.5);
        let want = 0.2 + 0.15 * (0.0 - 0.2) * 0.01 + 0.3 * 0.1 * 1.5;
        assert!((x - want).abs() < 1e-15);
        // The discrete AR(1) x' = a x + b n has stationary variance
        // b²/(1 − a²); check it by simulation over many correlation times.
        let a = 1.0 - ou.theta * ou.dt;
        let b = ou.sigma * ou.dt.sqrt();
        let stationary = b * b / (1.0 - a * a);
        let mut rng = seed::rng(11, &[]);
        let (mut x, mut sum2, mut count) = (0.0f64, 0.0, 0usize);
        for i in 0..2_000_000 {
            x = ou.advance(x, rng.sample(StandardNormal));
            if i > 10_000 {
                sum2 += x * x;
                count += 1;
            }
        }
        let var = sum2 / count as f64;
        // Samples are correlated over ~1/(θ dt) = 667 steps, so only ~3000
        // independent ones: allow 10 %.
        assert!((var / stationary - 1.0).abs() < 0.1, "{var} vs {stationary}");
    }

    #[test]
    fn bad_noise_values_are_named() {
        let ou = ActuatorNoiseConfig { sigma: -0.1, ..Default::default() };
        assert!(ou.validate("actuator_noise").unwrap_err().to_string().contains("actuator_noise.sigma"));
        let g = GyroNoise { bias_correlation_time_s: 0.0, ..GyroNoise::none() };
        assert!(g.validate("sim.gyro").unwrap_err().to_string().contains("sim.gyro.bias_correlation_time_s"));
    }
}
