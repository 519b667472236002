//! The environment's immutable parameters, derived once from the
//! configuration: the physics, the task's schedule, the reward, the noise
//! models and the observation layout every step reads.

use crate::airframe::Airframe;
use crate::config::Config;
use crate::dynamics::{RigKernel, RigidBodyModel, SimMode};
use crate::noise::{ActuatorNoiseConfig, GyroDiscrete};
use crate::observation::ObsConfig;
use crate::reward::RewardConfig;
use crate::task::Schedule;

/// Immutable parameters derived once from the configuration.
#[derive(Clone, Debug)]
pub(super) struct Params {
    /// Rig-mode physics.
    pub(super) kernel: RigKernel,
    /// The airframe (its motor time constants invert the rotor lag for
    /// `obs.duty_residual`).
    pub(super) airframe: Airframe,
    /// Free-mode physics (the reference model); `None` in rig mode.
    pub(super) free: Option<RigidBodyModel>,
    /// Step counts of the task.
    pub(super) schedule: Schedule,
    /// Rotor speed at duty 1, rad/s.
    pub(super) omega_max: f64,
    /// Normaliser of the `eeac` rate-error term, rad/s.
    pub(super) rate_scale: f64,
    /// Reward kind and α.
    pub(super) reward: RewardConfig,
    /// Actuator noise, if on.
    pub(super) ou: Option<ActuatorNoiseConfig>,
    /// Gyro noise constants, if any noise is configured.
    pub(super) gyro: Option<GyroDiscrete>,
    /// Rotor speed at reset, rad/s.
    pub(super) initial_rotor_rad_s: f64,
    /// Termination threshold on any body rate, rad/s.
    pub(super) terminate_above_rad_s: Option<f64>,
    /// `cont` suite: probability of a start from rest, and the bound of
    /// random initial rates (rad/s); `None` for suites that always start
    /// from rest.
    pub(super) random_start: Option<(f64, f64)>,
    /// What the observation holds beyond the paper's 7 values.
    pub(super) obs: ObsConfig,
    /// Length of one observation.
    pub(super) obs_dim: usize,
    /// Step, s.
    pub(super) dt: f64,
    /// The PID the actions are added to (`[residual]`), if on.
    pub(super) residual: Option<crate::pid::PidGains>,
}

impl Params {
    /// Derives the parameters of `config`.
    pub(super) fn new(config: &Config) -> Params {
        let sim = &config.sim;
        let omega_max = sim.airframe.max_rotor_speed_rad_s;
        let rate_scale = config.task.target_limit_rad_s.iter().copied().fold(0.0, f64::max);
        Params {
            kernel: RigKernel::new(sim),
            airframe: sim.airframe.clone(),
            free: (sim.mode == SimMode::Free).then(|| RigidBodyModel::new(sim)),
            schedule: Schedule::new(&config.task, sim.dt_s),
            omega_max,
            // A task whose targets are all zero still needs a finite scale.
            rate_scale: if rate_scale > 0.0 { rate_scale } else { std::f64::consts::TAU },
            reward: config.reward.clone(),
            ou: config.actuator_noise.enabled.then(|| config.actuator_noise.clone()),
            gyro: (!sim.gyro.is_silent()).then(|| sim.gyro.discrete(sim.dt_s)),
            initial_rotor_rad_s: config.task.initial_rotor_speed_fraction * omega_max,
            terminate_above_rad_s: config.task.terminate_above_rate_rad_s,
            random_start: (config.task.suite == crate::task::Suite::Cont)
                .then_some((config.task.cont_rest_probability, config.task.cont_initial_rate_limit_rad_s)),
            obs: config.obs.clone(),
            obs_dim: config.obs.dim(),
            dt: sim.dt_s,
            residual: config.residual.pid(),
        }
    }
}
