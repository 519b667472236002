//! The attitude-rate environment (docs/reference/simulator.md §3), vectorised.
//!
//! [`VecEnv`] steps `n` independent environments per call over flat,
//! structure-of-arrays state: no allocation per step, the physics in blocks
//! of [`LANES`] quadcopters that the compiler vectorises, auto-reset of
//! finished episodes. [`Env`] is the same machine with `n = 1` and a
//! per-step return value, for evaluation and scripts.
//!
//! One step, for each environment:
//! 1. the action `a ∈ R⁴` (the PWM duty the agent chose) is checked: a NaN
//!    or infinite value rejects the whole batch and changes nothing;
//!    With `[residual]` on, the duty is the PID's output for the observed
//!    rate error plus `a` (each environment keeps its own PID);
//! 2. Ornstein–Uhlenbeck noise is added and the sum clipped to [0, 1]
//!    (the paper's algorithm 1, line 7); rotor references are `u·ω_max`;
//! 3. the physics advances one `dt` (rig kernel, or the reference model in
//!    free mode);
//! 4. reward from the true rates and the rotor speeds before and after
//!    (less the optional shaft-power term of [`crate::reward`]);
//! 5. the gyro reads the rates; the observation is
//!    `(Ω* − Ω_gyro, ω/ω_max)` as f32 (GymFC's `AttFC_GyroErr-MotorVel_M4`),
//!    followed by the optional extensions of [`crate::observation`] (error
//!    integral, previous action, measured rate, duty residual, history);
//! 6. an episode at its length is *truncated*; one whose rates exceed the
//!    optional limit (or went non-finite) is *terminated*. Either way the
//!    last observation goes to `final_obs` (for the truncation bootstrap)
//!    and the environment resets in place.
//!
//! Randomness: each environment owns one generator, seeded by the caller
//! (see [`crate::seed`]), that draws its targets, noise and turn-on biases in
//! a fixed order. Same seeds and actions, same numbers, bit for bit.
//!
//! The parameters every step reads are derived once from the configuration
//! in `params`; step 5, what an environment observes, is `observe`.

use rand::RngExt;
use rand::SeedableRng;
use rand_distr::StandardNormal;

use crate::config::Config;
use crate::dynamics::{self, RigidBodyState, rotate_attitude};
use crate::error::{Error, Result};
use crate::metrics::StepInfo;
use crate::observation::BASE_OBS_DIM;
use crate::reward::{self, RewardKind};
use crate::seed::Rng;

mod observe;
mod params;

use params::Params;

pub use crate::dynamics::ACT_DIM;
/// Quadcopters per physics block of the vectorised step.
pub const LANES: usize = 4;

/// `n` environments stepped together over structure-of-arrays state.
#[derive(Clone, Debug)]
pub struct VecEnv {
    /// Derived configuration.
    p: Params,
    /// Number of environments.
    n: usize,
    /// One generator per environment.
    rngs: Vec<Rng>,
    /// True body rates `[axis][env]`, rad/s.
    omega: [Vec<f64>; 3],
    /// Rotor speeds `[motor][env]`, rad/s.
    rotor: [Vec<f64>; 4],
    /// Attitude quaternion `[w, x, y, z][env]`, body → world, for logging.
    attitude: [Vec<f64>; 4],
    /// Full state per environment in free mode; empty in rig mode.
    free_state: Vec<RigidBodyState>,
    /// Every target of the current episode, `[env * segments + segment]`.
    targets: Vec<[f64; 3]>,
    /// Index of the target in force, per environment.
    segment: Vec<u32>,
    /// Steps taken in the current episode, per environment.
    step_count: Vec<u32>,
    /// `cont` suite: step of the episode at which the target is next redrawn.
    next_change: Vec<u32>,
    /// Integral of the measured rate error `[axis][env]`, rad, clamped.
    integral: [Vec<f64>; 3],
    /// Duty the policy asked for at the previous step, clipped, `[motor][env]`.
    prev_action: [Vec<f32>; 4],
    /// Implied minus commanded duty of the last step, `[motor][env]`.
    residual: [Vec<f32>; 4],
    /// Past base observations `[env][frame][BASE_OBS_DIM]`, newest first.
    history: Vec<f32>,
    /// OU noise state `[motor][env]`.
    ou: [Vec<f64>; 4],
    /// Whether the current episode has actuator noise, per environment
    /// (all true unless `actuator_noise.episode_probability` < 1).
    ou_on: Vec<bool>,
    /// Gyro bias `[axis][env]`, rad/s.
    gyro_bias: [Vec<f64>; 3],
    /// Gyro turn-on bias `[axis][env]`, rad/s, drawn at reset.
    gyro_turn_on: [Vec<f64>; 3],
    /// Scratch: rotor references of the current step `[motor][env]`, rad/s.
    rotor_ref: [Vec<f64>; 4],
    /// Scratch: rotor speeds before the current step `[motor][env]`, rad/s
    /// (the `eeac` reward scores the change).
    rotor_prev: [Vec<f64>; 4],
    /// The residual's PID per environment (`[residual]`); empty when off.
    pids: Vec<crate::pid::PidController>,
    /// Scratch: the PID's duties plus the actions of the current step,
    /// `[env * ACT_DIM + motor]` (empty when `[residual]` is off).
    commanded: Vec<f32>,
    /// Whether `info` is filled.
    record_info: bool,
    /// Whether the rotor-change and spin-down charges are in the reward
    /// ([`VecEnv::set_change_charges`]).
    change_charges: bool,
    /// Per-environment record of the last step.
    info: Vec<StepInfo>,
    /// Observations `[env * obs_dim + k]` (after any auto-reset).
    obs: Vec<f32>,
    /// Last observation of episodes that ended in the last step.
    final_obs: Vec<f32>,
    /// Rewards of the last step.
    reward: Vec<f32>,
    /// Whether each environment terminated in the last step.
    terminated: Vec<bool>,
    /// Whether each environment was truncated in the last step.
    truncated: Vec<bool>,
}

impl VecEnv {
    /// Builds `seeds.len()` environments and resets each with its own seed.
    pub fn new(config: &Config, seeds: &[u64]) -> VecEnv {
        let p = Params::new(config);
        let n = seeds.len();
        let segments = p.schedule.segments();
        let zeros = || vec![0.0; n];
        let mut env = VecEnv {
            n,
            rngs: seeds.iter().map(|s| Rng::seed_from_u64(*s)).collect(),
            omega: std::array::from_fn(|_| zeros()),
            rotor: std::array::from_fn(|_| zeros()),
            attitude: std::array::from_fn(|_| zeros()),
            free_state: if p.free.is_some() { vec![RigidBodyState::at_rest(0.0); n] } else { Vec::new() },
            targets: vec![[0.0; 3]; n * segments],
            segment: vec![0; n],
            step_count: vec![0; n],
            next_change: vec![0; n],
            integral: std::array::from_fn(|_| zeros()),
            prev_action: std::array::from_fn(|_| vec![0.0; n]),
            residual: std::array::from_fn(|_| vec![0.0; n]),
            history: vec![0.0; n * p.obs.history * BASE_OBS_DIM],
            ou: std::array::from_fn(|_| zeros()),
            ou_on: vec![true; n],
            gyro_bias: std::array::from_fn(|_| zeros()),
            gyro_turn_on: std::array::from_fn(|_| zeros()),
            rotor_ref: std::array::from_fn(|_| zeros()),
            rotor_prev: std::array::from_fn(|_| zeros()),
            pids: p.residual.iter().flat_map(|g| vec![crate::pid::PidController::new(g.clone(), p.dt); n]).collect(),
            commanded: if p.residual.is_some() { vec![0.0; n * ACT_DIM] } else { Vec::new() },
            record_info: true,
            change_charges: true,
            info: vec![StepInfo::default(); n],
            obs: vec![0.0; n * p.obs_dim],
            final_obs: vec![0.0; n * p.obs_dim],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            p,
        };
        for e in 0..n {
            env.reset_one(e);
        }
        env
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Steps per episode.
    pub fn episode_steps(&self) -> u32 {
        self.p.schedule.episode_steps
    }

    /// Physics step, s.
    pub fn dt_s(&self) -> f64 {
        self.p.dt
    }

    /// Length of one observation (7 plus the configured extensions).
    pub fn obs_dim(&self) -> usize {
        self.p.obs_dim
    }

    /// Turns the per-step [`StepInfo`] record on or off (actors that need
    /// only observations and rewards save the stores).
    pub fn set_record_info(&mut self, on: bool) {
        self.record_info = on;
    }

    /// Puts the rotor-change and spin-down charges (`reward.rotor_change_weight`,
    /// `reward.spin_down_weight`) in the reward or leaves them out; they are
    /// in from the start. Actors leave them out of the rollouts of policies
    /// older than `reward.change_charges_from_step`.
    pub fn set_change_charges(&mut self, on: bool) {
        self.change_charges = on;
    }

    /// Current observations, `[env * obs_dim + k]`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Last observations of the episodes that ended in the last step
    /// (meaningful where `terminated` or `truncated` is set).
    pub fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }

    /// Rewards of the last step.
    pub fn rewards(&self) -> &[f32] {
        &self.reward
    }

    /// Termination flags of the last step.
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    /// Truncation flags of the last step.
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// What each environment did in the last step.
    pub fn info(&self) -> &[StepInfo] {
        &self.info
    }

    /// True body rates of environment `e`, rad/s.
    pub fn omega_rad_s(&self, e: usize) -> [f64; 3] {
        std::array::from_fn(|a| self.omega[a][e])
    }

    /// Rotor speeds of environment `e`, rad/s.
    pub fn rotor_rad_s(&self, e: usize) -> [f64; 4] {
        std::array::from_fn(|i| self.rotor[i][e])
    }

    /// Attitude quaternion `[w, x, y, z]` of environment `e` (body → world).
    pub fn attitude(&self, e: usize) -> [f64; 4] {
        std::array::from_fn(|k| self.attitude[k][e])
    }

    /// Target in force for environment `e`, rad/s.
    pub fn target_rad_s(&self, e: usize) -> [f64; 3] {
        let segments = self.p.schedule.segments();
        self.targets[e * segments + self.segment[e] as usize]
    }

    /// Free-mode state of environment `e` (`None` in rig mode).
    pub fn free_state(&self, e: usize) -> Option<&RigidBodyState> {
        self.free_state.get(e)
    }

    /// Starts a new episode in environment `e`, drawing from its generator:
    /// targets first (one per segment), then (`cont` only) the first hold's
    /// length and the initial state, then (only when
    /// `actuator_noise.episode_probability` < 1) whether the episode has
    /// actuator noise, then the gyro turn-on bias, then the first gyro
    /// sample.
    pub fn reset_one(&mut self, e: usize) {
        let segments = self.p.schedule.segments();
        for s in 0..segments {
            self.targets[e * segments + s] = self.p.schedule.draw_target(&mut self.rngs[e]);
        }
        self.segment[e] = 0;
        self.step_count[e] = 0;
        if let Some(pid) = self.pids.get_mut(e) {
            pid.reset();
        }
        self.next_change[e] = self.p.schedule.draw_hold_steps(&mut self.rngs[e]).unwrap_or(0);
        for a in 0..3 {
            self.omega[a][e] = 0.0;
            self.gyro_bias[a][e] = 0.0;
            self.integral[a][e] = 0.0;
        }
        for i in 0..4 {
            self.rotor[i][e] = self.p.initial_rotor_rad_s;
            self.ou[i][e] = self.p.ou.as_ref().map_or(0.0, |ou| ou.mu);
            self.prev_action[i][e] = 0.0;
            self.residual[i][e] = 0.0;
        }
        if let Some((rest_probability, rate_limit)) = self.p.random_start {
            let rng = &mut self.rngs[e];
            if rng.random::<f64>() >= rest_probability {
                for i in 0..4 {
                    self.rotor[i][e] = rng.random::<f64>() * self.p.omega_max;
                }
                for a in 0..3 {
                    self.omega[a][e] = if rate_limit > 0.0 { rng.random_range(-rate_limit..=rate_limit) } else { 0.0 };
                }
            }
        }
        if let Some(ou) = self.p.ou.as_ref().filter(|ou| ou.episode_probability < 1.0) {
            self.ou_on[e] = self.rngs[e].random::<f64>() < ou.episode_probability;
        }
        self.attitude[0][e] = 1.0;
        for k in 1..4 {
            self.attitude[k][e] = 0.0;
        }
        if let Some(s) = self.free_state.get_mut(e) {
            *s = RigidBodyState::at_rest(self.p.initial_rotor_rad_s);
            s.omega_rad_s = nalgebra::Vector3::new(self.omega[0][e], self.omega[1][e], self.omega[2][e]);
            s.rotor_rad_s = std::array::from_fn(|i| self.rotor[i][e]);
        }
        if let Some(g) = self.p.gyro {
            for a in 0..3 {
                let n: f64 = self.rngs[e].sample(StandardNormal);
                self.gyro_turn_on[a][e] = g.turn_on_sigma_rad_s * n;
            }
        }
        let gyro = self.read_gyro(e);
        self.write_obs(e, gyro);
        // The history starts as copies of the first observation.
        let h = self.p.obs.history;
        if h > 0 {
            let dim = self.p.obs_dim;
            let (base, hist) = (e * dim, e * h * BASE_OBS_DIM);
            for f in 0..h {
                let at = hist + f * BASE_OBS_DIM;
                for k in 0..BASE_OBS_DIM {
                    self.history[at + k] = self.obs[base + k];
                }
            }
            self.write_extensions(e, gyro);
        }
    }

    /// Resets every environment.
    pub fn reset_all(&mut self) {
        for e in 0..self.n {
            self.reset_one(e);
        }
    }

    /// Steps every environment with `actions` (`[env * ACT_DIM + motor]`,
    /// PWM duty). Rejects the batch, changing nothing, if it has the wrong
    /// length or holds a non-finite value.
    pub fn step(&mut self, actions: &[f32]) -> Result<()> {
        self.check_actions(actions)?;
        if self.pids.is_empty() {
            self.apply_actions(actions);
        } else {
            let mut commanded = std::mem::take(&mut self.commanded);
            self.add_residual_pid(actions, &mut commanded);
            self.apply_actions(&commanded);
            self.commanded = commanded;
        }
        self.advance_physics();
        for e in 0..self.n {
            self.finish_step(e);
        }
        Ok(())
    }

    fn check_actions(&self, actions: &[f32]) -> Result<()> {
        if actions.len() != self.n * ACT_DIM {
            return Err(Error::ActionShape { envs: self.n, expected: self.n * ACT_DIM, got: actions.len() });
        }
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(Error::NonFiniteAction { env: k / ACT_DIM, motor: k % ACT_DIM, value: actions[k] });
        }
        Ok(())
    }

    /// `commanded = PID duty + action` for every environment: each PID
    /// acts on the observation the action was chosen on, exactly as the PID
    /// baseline does ([`crate::pid::PidController::update_from_observation`]),
    /// so a zero action commands exactly the baseline's duty.
    fn add_residual_pid(&mut self, actions: &[f32], commanded: &mut [f32]) {
        let dim = self.p.obs_dim;
        for e in 0..self.n {
            let target = self.target_rad_s(e);
            let duty = self.pids[e].update_from_observation(&self.obs[e * dim..(e + 1) * dim], target);
            for i in 0..ACT_DIM {
                commanded[e * ACT_DIM + i] = duty[i] + actions[e * ACT_DIM + i];
            }
        }
    }

    /// Action + OU noise, clipped, to rotor references.
    fn apply_actions(&mut self, actions: &[f32]) {
        let omega_max = self.p.omega_max;
        if self.p.obs.previous_action || self.p.obs.duty_residual {
            for e in 0..self.n {
                for i in 0..ACT_DIM {
                    self.prev_action[i][e] = actions[e * ACT_DIM + i].clamp(0.0, 1.0);
                }
            }
        }
        match &self.p.ou {
            None => {
                for e in 0..self.n {
                    for i in 0..ACT_DIM {
                        let u = f64::from(actions[e * ACT_DIM + i]).clamp(0.0, 1.0);
                        self.rotor_ref[i][e] = u * omega_max;
                    }
                }
            }
            Some(ou) => {
                for e in 0..self.n {
                    if !self.ou_on[e] {
                        for i in 0..ACT_DIM {
                            let u = f64::from(actions[e * ACT_DIM + i]).clamp(0.0, 1.0);
                            self.rotor_ref[i][e] = u * omega_max;
                        }
                        continue;
                    }
                    for i in 0..ACT_DIM {
                        let n: f64 = self.rngs[e].sample(StandardNormal);
                        let x = ou.advance(self.ou[i][e], n);
                        self.ou[i][e] = x;
                        let u = (f64::from(actions[e * ACT_DIM + i]) + x).clamp(0.0, 1.0);
                        self.rotor_ref[i][e] = u * omega_max;
                    }
                }
            }
        }
        for i in 0..4 {
            self.rotor_prev[i].copy_from_slice(&self.rotor[i]);
        }
        if self.record_info {
            for e in 0..self.n {
                let info = &mut self.info[e];
                for i in 0..4 {
                    info.rotor_before_rad_s[i] = self.rotor[i][e];
                    info.applied_action[i] = self.rotor_ref[i][e] / omega_max;
                }
            }
        }
    }

    /// One physics step of every environment.
    fn advance_physics(&mut self) {
        if let Some(model) = &self.p.free {
            for e in 0..self.n {
                let s = &mut self.free_state[e];
                let w_ref = std::array::from_fn(|i| self.rotor_ref[i][e]);
                model.step(s, &w_ref, self.p.dt);
                for a in 0..3 {
                    self.omega[a][e] = s.omega_rad_s[a];
                }
                for i in 0..4 {
                    self.rotor[i][e] = s.rotor_rad_s[i];
                }
                let q = s.attitude.quaternion();
                for (k, v) in [q.w, q.i, q.j, q.k].into_iter().enumerate() {
                    self.attitude[k][e] = v;
                }
            }
            return;
        }
        let blocks = self.n / LANES;
        for b in 0..blocks {
            self.physics_block::<LANES>(b * LANES);
        }
        for e in blocks * LANES..self.n {
            self.physics_block::<1>(e);
        }
    }

    /// Rig physics of environments `start .. start + L`.
    #[inline(always)]
    fn physics_block<const L: usize>(&mut self, start: usize) {
        let range = start..start + L;
        let load = |v: &Vec<f64>| -> [f64; L] { v[range.clone()].try_into().expect("block lies inside the batch") };
        let mut omega: [[f64; L]; 3] = std::array::from_fn(|a| load(&self.omega[a]));
        let mut rotor: [[f64; L]; 4] = std::array::from_fn(|i| load(&self.rotor[i]));
        let rotor_ref: [[f64; L]; 4] = std::array::from_fn(|i| load(&self.rotor_ref[i]));
        let omega_mid: [[f64; L]; 3] = omega;
        self.p.kernel.step_lanes::<L>(&mut omega, &mut rotor, &rotor_ref);
        for a in 0..3 {
            self.omega[a][range.clone()].copy_from_slice(&omega[a]);
        }
        for i in 0..4 {
            self.rotor[i][range.clone()].copy_from_slice(&rotor[i]);
        }
        // Attitude for logging: rotate by the mean rate over the step.
        for l in 0..L {
            let e = start + l;
            let mean: [f64; 3] = std::array::from_fn(|a| 0.5 * (omega_mid[a][l] + omega[a][l]));
            let mut q = std::array::from_fn(|k| self.attitude[k][e]);
            rotate_attitude(&mut q, mean, self.p.dt);
            for (k, v) in q.into_iter().enumerate() {
                self.attitude[k][e] = v;
            }
        }
    }

    /// Reward, gyro, observation, episode bookkeeping and auto-reset of
    /// environment `e` after the physics step.
    #[inline]
    fn finish_step(&mut self, e: usize) {
        let target = self.target_rad_s(e);
        let omega = self.omega_rad_s(e);
        let rotor_after = self.rotor_rad_s(e);
        let error = [target[0] - omega[0], target[1] - omega[1], target[2] - omega[2]];
        let rotor_before: [f64; 4] = std::array::from_fn(|i| self.rotor_prev[i][e]);
        let terms = reward::eeac_terms(error, &rotor_before, &rotor_after, self.p.omega_max, self.p.rate_scale);
        let r_eeac = reward::eeac(terms, self.p.reward.alpha);
        let r_gymfc = reward::gymfc(error);
        let beta = self.p.reward.power_weight;
        let power = if beta > 0.0 { beta * reward::power_fraction(&rotor_after, self.p.omega_max) } else { 0.0 };
        let charged = if self.change_charges { 1.0 } else { 0.0 };
        let change = charged * self.p.reward.rotor_change_weight * terms.rotor_change;
        let d = charged * self.p.reward.spin_down_weight;
        let slowing = if d > 0.0 { d * reward::spin_down(&rotor_before, &rotor_after, self.p.omega_max) } else { 0.0 };
        self.reward[e] = (match self.p.reward.kind {
            RewardKind::Eeac => r_eeac,
            RewardKind::Gymfc => r_gymfc,
        } - power
            - change
            - slowing) as f32;

        let gyro = self.read_gyro(e);
        self.step_count[e] += 1;
        let steps = self.step_count[e];
        let diverged = !omega.iter().all(|o| o.is_finite())
            || self.p.terminate_above_rad_s.is_some_and(|lim| omega.iter().any(|o| o.abs() > lim));
        let terminated = diverged;
        let truncated = !terminated && steps >= self.p.schedule.episode_steps;
        self.terminated[e] = terminated;
        self.truncated[e] = truncated;

        if self.record_info {
            let info = &mut self.info[e];
            info.target_rad_s = target;
            info.omega_rad_s = omega;
            info.gyro_rad_s = gyro;
            info.rotor_after_rad_s = rotor_after;
            info.reward_eeac = r_eeac;
            info.reward_gymfc = r_gymfc;
            info.step_in_episode = steps;
        }

        // A new target takes effect for the next action, so the observation
        // that follows the change already shows it.
        let seg = self.segment[e] as usize;
        if self.p.schedule.change_steps.get(seg) == Some(&steps) {
            self.segment[e] += 1;
        }
        if self.next_change[e] == steps && !(terminated || truncated) {
            let segments = self.p.schedule.segments();
            self.targets[e * segments] = self.p.schedule.draw_target(&mut self.rngs[e]);
            let hold = self.p.schedule.draw_hold_steps(&mut self.rngs[e]).unwrap_or(0);
            self.next_change[e] = steps + hold;
        }
        if self.p.obs.duty_residual {
            for i in 0..4 {
                let implied = dynamics::implied_duty(&self.p.airframe, rotor_before[i], rotor_after[i], self.p.dt);
                self.residual[i][e] = (implied - f64::from(self.prev_action[i][e])) as f32;
            }
        }
        if self.p.obs_dim > BASE_OBS_DIM {
            let target = self.target_rad_s(e);
            self.advance_memory(e, std::array::from_fn(|a| target[a] - gyro[a]));
        }
        self.write_obs(e, gyro);
        if terminated || truncated {
            let (done, fresh) = (e * self.p.obs_dim, (e + 1) * self.p.obs_dim);
            self.final_obs[done..fresh].copy_from_slice(&self.obs[done..fresh]);
            self.reset_one(e);
        }
    }
}

/// One step of a single environment, as returned by [`Env::step`].
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Observation after the step (the episode's last one when it ended).
    pub obs: Vec<f32>,
    /// Reward of the configured kind.
    pub reward: f32,
    /// The episode ended by termination.
    pub terminated: bool,
    /// The episode ended at its time limit.
    pub truncated: bool,
    /// What happened during the step.
    pub info: StepInfo,
}

/// A single environment: [`VecEnv`] with one member and a per-step return.
/// After an episode ends, the next `step` continues in a fresh episode drawn
/// from the same generator.
#[derive(Clone, Debug)]
pub struct Env {
    /// The batch of one.
    inner: VecEnv,
}

impl Env {
    /// An environment seeded with `seed`, reset.
    pub fn new(config: &Config, seed: u64) -> Env {
        Env { inner: VecEnv::new(config, &[seed]) }
    }

    /// Starts a new episode (drawing from the environment's generator) and
    /// returns its first observation.
    pub fn reset(&mut self) -> Vec<f32> {
        self.inner.reset_one(0);
        self.observation().to_vec()
    }

    /// The current observation.
    pub fn observation(&self) -> &[f32] {
        &self.inner.obs
    }

    /// Length of one observation.
    pub fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }

    /// Steps with `action` (PWM duty per motor).
    pub fn step(&mut self, action: [f32; ACT_DIM]) -> Result<Step> {
        self.inner.step(&action)?;
        let done = self.inner.terminated[0] || self.inner.truncated[0];
        let obs = if done { &self.inner.final_obs } else { &self.inner.obs };
        Ok(Step {
            obs: obs.clone(),
            reward: self.inner.reward[0],
            terminated: self.inner.terminated[0],
            truncated: self.inner.truncated[0],
            info: self.inner.info[0],
        })
    }

    /// Steps per episode.
    pub fn episode_steps(&self) -> u32 {
        self.inner.episode_steps()
    }

    /// Physics step, s.
    pub fn dt_s(&self) -> f64 {
        self.inner.dt_s()
    }

    /// Target in force, rad/s.
    pub fn target_rad_s(&self) -> [f64; 3] {
        self.inner.target_rad_s(0)
    }

    /// True body rates, rad/s.
    pub fn omega_rad_s(&self) -> [f64; 3] {
        self.inner.omega_rad_s(0)
    }

    /// Rotor speeds, rad/s.
    pub fn rotor_rad_s(&self) -> [f64; 4] {
        self.inner.rotor_rad_s(0)
    }

    /// Attitude quaternion `[w, x, y, z]` (body → world).
    pub fn attitude(&self) -> [f64; 4] {
        self.inner.attitude(0)
    }

    /// The underlying batch of one.
    pub fn as_vec_env(&self) -> &VecEnv {
        &self.inner
    }
}

#[cfg(test)]
mod tests;
