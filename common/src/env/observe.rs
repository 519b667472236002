//! What each environment observes (docs/reference/simulator.md §3.4): the
//! gyro's reading of the true rates, the observation written from it (the
//! paper's 7 values, then the extensions of [`crate::observation`]), and
//! the memory those extensions read, carried from step to step (the error
//! integral and the history of base observations).

use super::VecEnv;
use crate::observation::BASE_OBS_DIM;

impl VecEnv {
    /// Gyro reading of environment `e` (advances its bias).
    #[inline]
    pub(super) fn read_gyro(&mut self, e: usize) -> [f64; 3] {
        let mut out = [self.omega[0][e], self.omega[1][e], self.omega[2][e]];
        if let Some(g) = self.p.gyro {
            for (a, o) in out.iter_mut().enumerate() {
                *o += g.sample(&mut self.gyro_bias[a][e], self.gyro_turn_on[a][e], &mut self.rngs[e]);
            }
        }
        out
    }

    /// Writes the observation of environment `e` from its state and the
    /// gyro reading `gyro`: the paper's 7 values, then the extensions.
    #[inline]
    pub(super) fn write_obs(&mut self, e: usize, gyro: [f64; 3]) {
        let target = self.target_rad_s(e);
        let dim = self.p.obs_dim;
        let o = &mut self.obs[e * dim..e * dim + BASE_OBS_DIM];
        for a in 0..3 {
            o[a] = (target[a] - gyro[a]) as f32;
        }
        for i in 0..4 {
            o[3 + i] = (self.rotor[i][e] / self.p.omega_max) as f32;
        }
        if dim > BASE_OBS_DIM {
            self.write_extensions(e, gyro);
        }
    }

    /// Writes the optional parts of environment `e`'s observation from its
    /// state (integral, previous action, history, the critic-only noise
    /// state: the OU value applied at the last step, μ at reset).
    #[inline]
    pub(super) fn write_extensions(&mut self, e: usize, gyro: [f64; 3]) {
        let dim = self.p.obs_dim;
        let o = &mut self.obs[e * dim..(e + 1) * dim];
        if let Some(at) = self.p.obs.integral_at() {
            for a in 0..3 {
                o[at + a] = self.integral[a][e] as f32;
            }
        }
        if let Some(at) = self.p.obs.previous_action_at() {
            for i in 0..4 {
                o[at + i] = self.prev_action[i][e];
            }
        }
        if let Some(at) = self.p.obs.measured_rate_at() {
            for a in 0..3 {
                o[at + a] = gyro[a] as f32;
            }
        }
        if let Some(at) = self.p.obs.duty_residual_at() {
            for i in 0..4 {
                o[at + i] = self.residual[i][e];
            }
        }
        let h = self.p.obs.history;
        if h > 0 {
            let at = self.p.obs.history_at();
            let hist = e * h * BASE_OBS_DIM;
            o[at..at + h * BASE_OBS_DIM].copy_from_slice(&self.history[hist..hist + h * BASE_OBS_DIM]);
        }
        if self.p.obs.critic_actuator_noise {
            let at = self.p.obs.critic_inputs().start;
            let noisy = self.p.ou.is_some() && self.ou_on[e];
            for i in 0..4 {
                o[at + i] = if noisy { self.ou[i][e] as f32 } else { 0.0 };
            }
        }
    }

    /// Before a new observation is written: pushes environment `e`'s
    /// current base observation onto its history and integrates the
    /// measured error `error_rad_s` over the step.
    #[inline]
    pub(super) fn advance_memory(&mut self, e: usize, error_rad_s: [f64; 3]) {
        if self.p.obs.error_integral {
            let limit = self.p.obs.integral_limit_rad;
            let band = self.p.obs.integral_band_rad_s.unwrap_or(f64::INFINITY);
            for a in 0..3 {
                if error_rad_s[a].abs() <= band {
                    self.integral[a][e] = (self.integral[a][e] + error_rad_s[a] * self.p.dt).clamp(-limit, limit);
                }
            }
        }
        let h = self.p.obs.history;
        if h > 0 {
            let hist = e * h * BASE_OBS_DIM;
            self.history.copy_within(hist..hist + (h - 1) * BASE_OBS_DIM, hist + BASE_OBS_DIM);
            let base = e * self.p.obs_dim;
            let (history, obs) = (&mut self.history, &self.obs);
            history[hist..hist + BASE_OBS_DIM].copy_from_slice(&obs[base..base + BASE_OBS_DIM]);
        }
    }
}
