//! The one configuration root of a run, parsed from TOML and validated once.
//!
//! Every section rejects unknown keys (`deny_unknown_fields`), every number is
//! checked for range and finiteness, and every error names the dotted key
//! that is wrong. Sections that have presets (`sim.airframe`, `sim.gyro`,
//! `pid`) take either a preset name or a full table:
//!
//! ```toml
//! [sim]
//! gyro = "adis16448"        # a preset by name
//!
//! [sim.airframe]            # or a whole table of your own
//! name = "my-quad"
//! # ...
//! ```
//!
//! The defaults are written out in `configs/default.toml`; a test keeps that
//! file and [`Config::default`] identical.

use serde::{Deserialize, Serialize};

use crate::dynamics::SimConfig;
use crate::error::{Error, Result};
use crate::metrics::MetricsConfig;
use crate::noise::ActuatorNoiseConfig;
use crate::observation::ObsConfig;
use crate::pid::{PidGains, ResidualConfig};
use crate::reward::RewardConfig;
use crate::task::{Schedule, Suite, TaskConfig};
use crate::train::{PpoConfig, RunConfig};
use crate::validate::{Validate, preset_or_table};

/// The configuration root: everything that defines the simulated task and
/// how it is scored. Each component is handed only its own section.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Physics: mode, time step, airframe, gyro.
    pub sim: SimConfig,
    /// Episodes, targets and termination.
    pub task: TaskConfig,
    /// What the policy observes beyond the paper's 7 values.
    pub obs: ObsConfig,
    /// Which reward the environment returns, and its weights.
    pub reward: RewardConfig,
    /// Ornstein–Uhlenbeck noise added to the agent's actions.
    pub actuator_noise: ActuatorNoiseConfig,
    /// Gains of the PID baseline.
    #[serde(deserialize_with = "preset_or_table")]
    pub pid: PidGains,
    /// A PID the policy's action is added to (off by default).
    pub residual: ResidualConfig,
    /// Constants of the energy measures.
    pub metrics: MetricsConfig,
    /// PPO hyperparameters.
    pub ppo: PpoConfig,
    /// Seed, length, checkpoints and actors of a training run.
    pub run: RunConfig,
}

impl Config {
    /// Parses and validates a TOML document. Keys left out take their
    /// defaults.
    pub fn from_toml_str(text: &str) -> Result<Config> {
        let config: Config = toml::from_str(text).map_err(|e| Error::ConfigParse(e.to_string()))?;
        config.validate("")?;
        Ok(config)
    }

    /// A shipped preset (`configs/<name>.toml`): `eeac`, `paper` or
    /// `gymfc-ppo`.
    pub fn preset(name: &str) -> Result<Config> {
        let text = PRESETS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t).ok_or_else(|| Error::UnknownPreset {
            kind: "run",
            name: name.to_owned(),
            known: PRESETS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "),
        })?;
        Config::from_toml_str(text)
    }

    /// Environment steps of one update: `run.actors × run.envs_per_actor ×
    /// ppo.num_steps`, the steps each policy version adds to training.
    pub fn steps_per_update(&self) -> u64 {
        (self.run.total_envs() * self.ppo.num_steps) as u64
    }

    /// The configuration as a complete TOML document (every key written out),
    /// suitable for saving beside a run so it can be reproduced.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("every configuration type serialises to TOML")
    }
}

impl Validate for Config {
    fn validate(&self, _key: &str) -> Result<()> {
        self.sim.validate("sim")?;
        self.task.validate("task")?;
        self.obs.validate("obs")?;
        self.reward.validate("reward")?;
        self.actuator_noise.validate("actuator_noise")?;
        self.pid.validate("pid")?;
        self.residual.validate("residual")?;
        self.metrics.validate("metrics")?;
        self.ppo.validate("ppo")?;
        self.run.validate("run")?;
        // Change times are checked in seconds by the task; at this step size
        // they must also land on distinct steps inside the episode.
        for (suite, key) in [(Suite::Step, "task.step_change_times_s"), (Suite::Hold, "task.hold_change_times_s")] {
            let task = TaskConfig { suite, ..self.task.clone() };
            let schedule = Schedule::new(&task, self.sim.dt_s);
            let mut last = 0;
            for (i, s) in schedule.change_steps.iter().enumerate() {
                if *s <= last || *s >= schedule.episode_steps {
                    return Err(Error::ConfigInvalid {
                        key: format!("{key}[{i}]"),
                        reason: format!(
                            "falls on step {s} at sim.dt_s = {}, which is not after the previous change and inside the episode",
                            self.sim.dt_s
                        ),
                    });
                }
                last = *s;
            }
        }
        let batch = self.steps_per_update();
        if self.ppo.minibatch_size as u64 > batch {
            return Err(Error::ConfigInvalid {
                key: "ppo.minibatch_size".into(),
                reason: format!(
                    "{} is larger than a rollout batch (ppo.num_steps x run.actors x run.envs_per_actor = {batch})",
                    self.ppo.minibatch_size,
                ),
            });
        }
        Ok(())
    }
}

/// `(name, TOML)` of the shipped run presets.
pub const PRESETS: &[(&str, &str)] = &[
    ("eeac", include_str!("../../configs/eeac.toml")),
    ("paper", include_str!("../../configs/paper.toml")),
    ("gymfc-ppo", include_str!("../../configs/gymfc-ppo.toml")),
    ("best", include_str!("../../configs/best.toml")),
];

#[cfg(test)]
mod tests {
    use super::*;

    /// `configs/default.toml` documents the defaults: it must stay equal to
    /// them.
    #[test]
    fn shipped_default_file_equals_code_defaults() {
        let text = include_str!("../../configs/default.toml");
        assert_eq!(Config::from_toml_str(text).expect("default.toml is valid"), Config::default());
    }

    #[test]
    fn presets_load_and_differ_where_documented() {
        let paper = Config::preset("paper").expect("paper preset");
        let eeac = Config::preset("eeac").expect("eeac preset");
        let gymfc = Config::preset("gymfc-ppo").expect("gymfc-ppo preset");
        // `paper` is the code's defaults: the paper's method and Table I.
        assert_eq!(paper, Config::default());
        assert_eq!((paper.ppo.learning_rate, paper.reward.alpha), (1e-4, 10.0));
        // `eeac` keeps the paper's method and changes three PPO/reward settings.
        assert_eq!(eeac.ppo.head, crate::nn::Head::Sigmoid);
        assert!(eeac.actuator_noise.enabled && eeac.actuator_noise.episode_probability == 1.0);
        assert_eq!((eeac.actuator_noise.theta, eeac.actuator_noise.sigma), (0.15, 0.3));
        assert_eq!(eeac.reward.kind, crate::reward::RewardKind::Eeac);
        assert_eq!((eeac.ppo.learning_rate, eeac.reward.alpha), (3e-4, 3.0));
        assert!((eeac.ppo.log_std_init - 0.25f64.ln()).abs() < 1e-12);
        assert_eq!((eeac.task.clone(), eeac.obs.clone()), (paper.task.clone(), paper.obs.clone()));
        // `gymfc-ppo`: GymFC's head, reward and no noise, on the same task.
        assert_eq!(gymfc.ppo.head, crate::nn::Head::Linear);
        assert!(!gymfc.actuator_noise.enabled);
        assert_eq!(gymfc.reward.kind, crate::reward::RewardKind::Gymfc);
        assert_eq!((gymfc.task.clone(), gymfc.obs.clone()), (eeac.task.clone(), eeac.obs.clone()));
        // Table I's horizon, epochs, minibatch, discounting and length hold in all.
        for c in [&paper, &eeac, &gymfc] {
            assert_eq!((c.ppo.num_steps, c.ppo.update_epochs, c.ppo.minibatch_size), (500, 5, 32));
            assert_eq!((c.ppo.gamma, c.ppo.gae_lambda), (0.99, 0.95));
            assert!(c.ppo.anneal_lr);
            assert_eq!((c.run.total_steps, c.run.checkpoint_every_steps), (10_000_000, 100_000));
        }
        assert!(Config::preset("fast").expect_err("unknown").to_string().contains("gymfc-ppo"));
    }

    /// `best` is `gymfc-ppo` with the levers its header names, and nothing
    /// else: a change of a lever is a change of this test.
    #[test]
    fn best_is_gymfc_ppo_with_its_named_levers() {
        let best = Config::preset("best").expect("best preset");
        let mut want = Config::preset("gymfc-ppo").expect("gymfc-ppo preset");
        want.obs.error_integral = true;
        want.obs.integral_limit_rad = 0.02;
        want.obs.measured_rate = true;
        want.ppo.learning_rate = 1e-4;
        // ln 0.05 as the sweep that chose it wrote it (configs/best.toml).
        want.ppo.log_std_init = -2.995732273553991;
        want.reward.power_weight = 0.03;
        want.reward.command_change_weight = 3.0;
        want.run.total_steps = 5_000_000;
        want.actuator_noise.enabled = true;
        let efficient = Config::from_toml_str(include_str!("../../configs/pid-efficient.toml")).expect("valid").pid;
        want.residual = ResidualConfig { enabled: true, throttle: efficient.throttle, gains: efficient };
        assert_eq!(best, want);
        // The paper's OU noise, in every training episode.
        assert_eq!(best.actuator_noise, Config::preset("paper").expect("paper preset").actuator_noise);
        assert_eq!(best.run.total_steps, 5_000_000);
        assert!(best.ppo.anneal_lr, "the learning rate anneals over the whole budget");
    }

    /// The efficient PID reference of experiments/README.md §4.10 is a valid
    /// configuration whose PID limits every axis's command.
    #[test]
    fn efficient_pid_reference_is_valid_and_limits_every_axis() {
        let text = include_str!("../../configs/pid-efficient.toml");
        let config = Config::from_toml_str(text).expect("pid-efficient.toml is valid");
        let limits = config.pid.command_limit.expect("a command limit");
        assert!(limits.iter().all(|l| *l > 0.0 && *l < 1.0), "{limits:?}");
        assert!(config.pid.throttle < 0.5);
        assert_eq!(Config { pid: crate::pid::PidGains::iris(), ..config }, Config::default(), "only [pid] is set");
    }

    /// The low-throttle PID reference of experiments/README.md §3.7 is the `iris`
    /// PID with only its base duty moved.
    #[test]
    fn low_throttle_pid_reference_is_iris_with_another_throttle() {
        let text = include_str!("../../configs/pid-low-throttle.toml");
        let config = Config::from_toml_str(text).expect("pid-low-throttle.toml is valid");
        let iris = crate::pid::PidGains::iris();
        assert_eq!(config.pid.throttle, 0.3);
        let moved = crate::pid::PidGains { name: iris.name.clone(), throttle: iris.throttle, ..config.pid.clone() };
        assert_eq!(moved, iris);
        assert_eq!(Config { pid: iris, ..config }, Config::default());
    }

    /// `configs/eeac-integral.toml` is the `eeac` preset with the small
    /// error integral, 0.5 s training episodes and γ 0.985, and nothing else.
    #[test]
    fn eeac_integral_is_the_eeac_preset_with_a_small_integral() {
        let text = include_str!("../../configs/eeac-integral.toml");
        let config = Config::from_toml_str(text).expect("eeac-integral.toml is valid");
        assert!(config.obs.error_integral);
        assert_eq!(config.obs.integral_limit_rad, 0.05);
        assert_eq!(config.task.ep_episode_s, 1.0 / 2.0);
        assert_eq!(config.ppo.gamma, 0.985);
        let eeac = Config::preset("eeac").expect("eeac preset");
        let ppo = crate::train::PpoConfig { gamma: eeac.ppo.gamma, ..config.ppo.clone() };
        assert_eq!(Config { obs: eeac.obs.clone(), task: eeac.task.clone(), ppo, ..config }, eeac);
    }

    /// `configs/eeac-power.toml` is `configs/eeac-integral.toml` with the
    /// shaft-power charge, and nothing else.
    #[test]
    fn eeac_power_is_eeac_integral_with_a_power_charge() {
        let config = Config::from_toml_str(include_str!("../../configs/eeac-power.toml")).expect("valid");
        let integral = Config::from_toml_str(include_str!("../../configs/eeac-integral.toml")).expect("valid");
        assert_eq!(config.reward.power_weight, 0.03);
        assert_eq!(integral.reward.power_weight, 0.0);
        assert_eq!(Config { reward: integral.reward.clone(), ..config }, integral);
    }

    /// `configs/eeac-low-energy.toml` is the `eeac` preset with the small
    /// integral, a starting duty of 0.3 and 0.5 s training episodes, and
    /// nothing else.
    #[test]
    fn eeac_low_energy_is_the_eeac_preset_with_three_changes() {
        let text = include_str!("../../configs/eeac-low-energy.toml");
        let config = Config::from_toml_str(text).expect("eeac-low-energy.toml is valid");
        assert!(config.obs.error_integral);
        assert_eq!(config.obs.integral_limit_rad, 0.05);
        assert_eq!(config.ppo.initial_mean_duty, Some(0.3));
        assert_eq!(config.task.ep_episode_s, 1.0 / 2.0);
        let eeac = Config::preset("eeac").expect("eeac preset");
        let ppo = crate::train::PpoConfig { initial_mean_duty: None, ..config.ppo.clone() };
        assert_eq!(Config { obs: eeac.obs.clone(), task: eeac.task.clone(), ppo, ..config }, eeac);
    }

    #[test]
    fn defaults_validate_and_round_trip_through_toml() {
        let config = Config::default();
        config.validate("").expect("defaults are valid");
        let again = Config::from_toml_str(&config.to_toml_string()).expect("round trip parses");
        assert_eq!(again, config);
    }

    #[test]
    fn empty_document_gives_defaults() {
        assert_eq!(Config::from_toml_str("").expect("empty is valid"), Config::default());
    }

    #[test]
    fn unknown_key_is_named() {
        let err = Config::from_toml_str("[sim]\ndt = 0.001\n").unwrap_err().to_string();
        assert!(err.contains("unknown field `dt`"), "{err}");
        assert!(err.contains("line 2"), "{err}");
        let err = Config::from_toml_str("[simulation]\n").unwrap_err().to_string();
        assert!(err.contains("unknown field `simulation`"), "{err}");
    }

    #[test]
    fn negative_time_constant_is_named() {
        let text = "[sim.airframe]\nname='x'\nmass_kg=1.0\ninertia_kg_m2=[0.03,0.03,0.05]\n\
            rotor_positions_m=[[0.1,-0.1],[0.1,0.1],[-0.1,0.1],[-0.1,-0.1]]\n\
            rotor_spin=['ccw','cw','ccw','cw']\nthrust_coefficient_n_s2_per_rad2=5e-6\n\
            moment_constant_m=0.06\nmax_rotor_speed_rad_s=1000.0\nmotor_time_constant_up_s=-0.01\n\
            motor_time_constant_down_s=0.02\npropeller_diameter_m=0.25\nrotor_drag_coefficient=0.0\n\
            rotor_inertia_kg_m2=0.0\n";
        let err = Config::from_toml_str(text).unwrap_err().to_string();
        assert!(err.contains("sim.airframe.motor_time_constant_up_s"), "{err}");
        assert!(err.contains("-0.01"), "{err}");
    }

    #[test]
    fn nan_is_named() {
        let err = Config::from_toml_str("[sim]\ndt_s = nan\n").unwrap_err().to_string();
        assert!(err.contains("sim.dt_s") && err.contains("NaN"), "{err}");
        let err = Config::from_toml_str("[reward]\nalpha = nan\n").unwrap_err().to_string();
        assert!(err.contains("reward.alpha"), "{err}");
    }

    #[test]
    fn change_times_that_collide_on_a_step_are_refused() {
        let err = Config::from_toml_str("[task]\nstep_change_times_s = [0.75, 0.7504]\n").unwrap_err().to_string();
        assert!(err.contains("task.step_change_times_s[1]"), "{err}");
        let err = Config::from_toml_str("[sim.airframe]\nname = 'x'\nmass_kg = 1.0\ninertia_kg_m2 = [0.03, 0.03, 0.05]\n\
            rotor_positions_m = [[0.1, -0.1], [0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1]]\nrotor_spin = ['ccw', 'cw', 'ccw', 'cw']\n\
            thrust_coefficient_n_s2_per_rad2 = 5e-6\nmoment_constant_m = 0.06\nmax_rotor_speed_rad_s = 1000.0\n\
            motor_time_constant_up_s = 0.01\nmotor_time_constant_down_s = 0.02\npropeller_diameter_m = 0.25\n\
            rotor_drag_coefficient = 0.0\nrotor_inertia_kg_m2 = -1e-5\n").unwrap_err().to_string();
        assert!(err.contains("sim.airframe.rotor_inertia_kg_m2"), "{err}");
    }

    #[test]
    fn write_failure_cap_is_checked() {
        for (value, want) in [("0", "must lie in [1, 1000000], got 0"), ("-1", "invalid value")] {
            let err = Config::from_toml_str(&format!("[run]\nmax_write_failures = {value}\n")).unwrap_err().to_string();
            assert!(err.contains("max_write_failures") && err.contains(want), "{err}");
        }
        let c = Config::from_toml_str("[run]\nmax_write_failures = 10\n").expect("valid");
        assert_eq!(c.run.max_write_failures, 10);
    }

    #[test]
    fn wrong_type_is_named() {
        let err = Config::from_toml_str("[task]\nsuite = 3\n").unwrap_err().to_string();
        assert!(err.contains("suite"), "{err}");
        let err = Config::from_toml_str("[task]\nsuite = \"loop\"\n").unwrap_err().to_string();
        assert!(err.contains("loop") && err.contains("ep"), "{err}");
    }

    #[test]
    fn presets_by_name_and_unknown_preset() {
        let config = Config::from_toml_str("pid = \"gymfc\"\n[sim]\ngyro = \"adis16448\"\n").expect("valid");
        assert_eq!(config.pid.name, "gymfc");
        assert_eq!(config.sim.gyro.name, "adis16448");
        let err = Config::from_toml_str("[sim]\nairframe = \"hexa\"\n").unwrap_err().to_string();
        assert!(err.contains("hexa") && err.contains("iris"), "{err}");
    }
}
