//! The quadcopter model: rotor lag, thrust and reaction torque, and the
//! rigid-body equations, integrated with RK4.
//!
//! Two implementations share one set of equations (docs/reference/simulator.md §2):
//!
//! * [`RigKernel`] — the hot path. Rig mode only (rotation about a fixed
//!   centre, gravity off, as GymFC's ball-joint rig and the paper). Every
//!   constant is derived once; the step is branch-light straight-line code
//!   on plain `f64`s so that the vectorised environment can run it over
//!   structure-of-arrays state.
//! * [`RigidBodyModel`] — the reference: the full 13-state model (position,
//!   velocity, attitude quaternion, body rates) written with nalgebra for
//!   readability. It drives the optional free-flight mode (gravity, thrust,
//!   PX4 rotor drag) and is the independent reference the kernel is tested
//!   against.
//!
//! Motor model (PX4 `gazebo_motor_model` semantics): the reference speed is
//! `ω_ref = u·ω_max` for a duty `u ∈ [0, 1]`; each rotor follows a first-order
//! lag with `τ_up` while speeding up and `τ_down` while slowing down. Over one
//! step the command is held, so the rotor speed is known in closed form,
//! `ω(t) = ω_ref + (ω₀ − ω_ref)·e^{−t/τ}`, and the integrator evaluates the
//! torque at the exact rotor speeds of its stage times (0, h/2, h) instead of
//! holding them constant. Rotor speeds are clamped to `[0, ω_max]` at the end
//! of each step (a no-op for in-range inputs, kept as a guard).
//!
//! Optional rotor-inertia reaction (`sim.rotor_inertia_reaction`): the rotors'
//! angular momentum `h = J_r Σ s_i ω_i` along body z (`s_i` the rotor's spin
//! axis z-component) adds `−Ω × (0,0,h) − (0,0,ḣ)` to the body torque, i.e.
//! the gyroscopic coupling and the yaw kick of accelerating rotors.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::airframe::Airframe;
use crate::error::Result;
use crate::noise::GyroNoise;
use crate::validate::{Validate, check_positive, join, preset_or_table};

/// Standard gravity, m/s² (ISO 80000-3).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// What is simulated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SimMode {
    /// Rotation only, about a fixed centre, gravity off (GymFC's rig and the
    /// paper's setting). The default and the only mode of the fast kernel.
    #[default]
    Rig,
    /// Free flight: gravity, thrust, position and velocity, PX4 rotor drag.
    /// The paper names it as future work; stepped by the reference model.
    Free,
}

/// The `[sim]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Rig (rotation only) or free flight.
    pub mode: SimMode,
    /// Physics and control step, s. One env step is one physics step, as in
    /// GymFC (1 ms).
    pub dt_s: f64,
    /// Airframe preset name or table.
    #[serde(deserialize_with = "preset_or_table")]
    pub airframe: Airframe,
    /// Gyro noise preset name or table.
    #[serde(deserialize_with = "preset_or_table")]
    pub gyro: GyroNoise,
    /// Whether the rotors' angular momentum acts on the body (off by default,
    /// as in GymFC's Iris model).
    pub rotor_inertia_reaction: bool,
    /// Gravity in free mode, m/s².
    pub gravity_m_s2: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            mode: SimMode::Rig,
            dt_s: 0.001,
            airframe: Airframe::iris(),
            gyro: GyroNoise::none(),
            rotor_inertia_reaction: false,
            gravity_m_s2: STANDARD_GRAVITY_M_S2,
        }
    }
}

impl Validate for SimConfig {
    fn validate(&self, key: &str) -> Result<()> {
        check_positive(&join(key, "dt_s"), self.dt_s)?;
        if self.dt_s > 0.05 {
            return Err(crate::Error::ConfigInvalid {
                key: join(key, "dt_s"),
                reason: format!("{} s is too coarse for the motor lag (must be <= 0.05 s)", self.dt_s),
            });
        }
        self.airframe.validate(&join(key, "airframe"))?;
        self.gyro.validate(&join(key, "gyro"))?;
        crate::validate::check_non_negative(&join(key, "gravity_m_s2"), self.gravity_m_s2)
    }
}

/// The exact rotor speed after `t` seconds of holding the reference
/// `omega_ref`, with the time constant chosen by direction.
#[inline]
pub fn rotor_speed_after(airframe: &Airframe, omega0: f64, omega_ref: f64, t: f64) -> f64 {
    let tau = if omega_ref > omega0 { airframe.motor_time_constant_up_s } else { airframe.motor_time_constant_down_s };
    omega_ref + (omega0 - omega_ref) * (-t / tau).exp()
}

/// The duty that explains a rotor going from `omega0` to `omega1` in one
/// step of `dt` s: the inverse of [`rotor_speed_after`] over one step,
/// `ω_ref = ω₀ + (ω₁ − ω₀)/(1 − e^{−dt/τ})` with τ chosen by the direction
/// the rotor moved, divided by ω_max. Exact for any duty in [0, 1] (the
/// rotor then stays inside `[0, ω_max]`, so the end-of-step clamp does not
/// act); a controller with rotor-speed telemetry and the motor's two time
/// constants computes the same number.
#[inline]
pub fn implied_duty(airframe: &Airframe, omega0: f64, omega1: f64, dt: f64) -> f64 {
    let tau = if omega1 > omega0 { airframe.motor_time_constant_up_s } else { airframe.motor_time_constant_down_s };
    (omega0 + (omega1 - omega0) / lag_reach(dt, tau)) / airframe.max_rotor_speed_rad_s
}

/// The share of the gap to its reference that a rotor with time constant
/// `tau` closes over `dt` s, `1 − e^{−dt/τ}`.
#[inline]
pub fn lag_reach(dt: f64, tau: f64) -> f64 {
    -(-dt / tau).exp_m1()
}

/// Precomputed constants of one rig-mode step: the fast kernel.
#[derive(Clone, Debug)]
pub struct RigKernel {
    /// Step, s.
    dt: f64,
    /// Rotor speed at duty 1, rad/s.
    omega_max: f64,
    /// `e^{−(h/2)/τ_up}`, `e^{−h/τ_up}`.
    decay_up: [f64; 2],
    /// `e^{−(h/2)/τ_down}`, `e^{−h/τ_down}`.
    decay_down: [f64; 2],
    /// `1/τ_up`, `1/τ_down`, for the rotor acceleration.
    inv_tau: [f64; 2],
    /// Torque per squared rotor speed, rows roll/pitch/yaw (see
    /// [`Airframe::torque_matrix`]).
    torque: [[f64; 4]; 3],
    /// `J_r · s_i`: rotor angular momentum along z per rad/s; zero when the
    /// rotor-inertia reaction is off.
    rotor_momentum: [f64; 4],
    /// Principal inertia, kg·m².
    inertia: [f64; 3],
    /// Reciprocal principal inertia, 1/(kg·m²).
    inv_inertia: [f64; 3],
}

impl RigKernel {
    /// Derives the kernel constants from the `[sim]` section.
    pub fn new(sim: &SimConfig) -> RigKernel {
        let a = &sim.airframe;
        let h = sim.dt_s;
        let decay = |tau: f64| [(-0.5 * h / tau).exp(), (-h / tau).exp()];
        let j_r = if sim.rotor_inertia_reaction { a.rotor_inertia_kg_m2 } else { 0.0 };
        RigKernel {
            dt: h,
            omega_max: a.max_rotor_speed_rad_s,
            decay_up: decay(a.motor_time_constant_up_s),
            decay_down: decay(a.motor_time_constant_down_s),
            inv_tau: [1.0 / a.motor_time_constant_up_s, 1.0 / a.motor_time_constant_down_s],
            torque: a.torque_matrix(),
            rotor_momentum: std::array::from_fn(|i| j_r * a.rotor_spin[i].axis_z()),
            inertia: a.inertia_kg_m2,
            inv_inertia: a.inertia_kg_m2.map(|j| 1.0 / j),
        }
    }

    /// Step length, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Rotor speed at duty 1, rad/s.
    pub fn omega_max(&self) -> f64 {
        self.omega_max
    }

    /// Body torque (roll, pitch, yaw), N·m, from thrust and reaction torque
    /// at rotor speeds `w`, for `L` independent lanes.
    #[inline(always)]
    fn rotor_torque<const L: usize>(&self, w: &[[f64; L]; 4]) -> [[f64; L]; 3] {
        let mut out = [[0.0; L]; 3];
        for (axis, row) in self.torque.iter().enumerate() {
            for l in 0..L {
                out[axis][l] = row[0] * (w[0][l] * w[0][l])
                    + row[1] * (w[1][l] * w[1][l])
                    + row[2] * (w[2][l] * w[2][l])
                    + row[3] * (w[3][l] * w[3][l]);
            }
        }
        out
    }

    /// Rotor angular momentum along body z (or its rate, given rotor
    /// accelerations), for `L` lanes.
    #[inline(always)]
    fn rotor_momentum<const L: usize>(&self, w: &[[f64; L]; 4]) -> [f64; L] {
        let m = &self.rotor_momentum;
        std::array::from_fn(|l| m[0] * w[0][l] + m[1] * w[1][l] + m[2] * w[2][l] + m[3] * w[3][l])
    }

    /// Body angular acceleration from Euler's equation for diagonal `J`:
    /// `J Ω̇ = τ − Ω × (J Ω + (0, 0, h_r)) − (0, 0, ḣ_r)`, for `L` lanes.
    #[inline(always)]
    fn omega_dot<const L: usize>(
        &self,
        o: &[[f64; L]; 3],
        tq: &[[f64; L]; 3],
        h_r: &[f64; L],
        h_r_dot: &[f64; L],
    ) -> [[f64; L]; 3] {
        let j = &self.inertia;
        let inv = &self.inv_inertia;
        let mut out = [[0.0; L]; 3];
        for l in 0..L {
            let (x, y, z) = (o[0][l], o[1][l], o[2][l]);
            let (lx, ly, lz) = (j[0] * x, j[1] * y, j[2] * z + h_r[l]);
            out[0][l] = (tq[0][l] - (y * lz - z * ly)) * inv[0];
            out[1][l] = (tq[1][l] - (z * lx - x * lz)) * inv[1];
            out[2][l] = (tq[2][l] - (x * ly - y * lx) - h_r_dot[l]) * inv[2];
        }
        out
    }

    /// Advances body rates `omega` (rad/s) and rotor speeds `rotor` (rad/s)
    /// of one quadcopter by one step with the rotor references `rotor_ref`
    /// (rad/s) held.
    #[inline]
    pub fn step(&self, omega: &mut [f64; 3], rotor: &mut [f64; 4], rotor_ref: &[f64; 4]) {
        let mut o = omega.map(|v| [v]);
        let mut w = rotor.map(|v| [v]);
        self.step_lanes::<1>(&mut o, &mut w, &rotor_ref.map(|v| [v]));
        *omega = o.map(|v| v[0]);
        *rotor = w.map(|v| v[0]);
    }

    /// [`RigKernel::step`] for `L` independent quadcopters at once, state laid
    /// out as `[variable][lane]`. Each lane performs exactly the operations of
    /// the one-quadcopter step, so results are bit-identical to it; the lane
    /// loops are what the compiler turns into SIMD.
    #[inline(always)]
    pub fn step_lanes<const L: usize>(
        &self,
        omega: &mut [[f64; L]; 3],
        rotor: &mut [[f64; L]; 4],
        rotor_ref: &[[f64; L]; 4],
    ) {
        let mut w_half = [[0.0; L]; 4];
        let mut w_end = [[0.0; L]; 4];
        // Rotor accelerations at t = 0, h/2, h (for the reaction term).
        let mut w_dot = [[[0.0; L]; 4]; 3];
        for i in 0..4 {
            for l in 0..L {
                let up = rotor_ref[i][l] > rotor[i][l];
                let d_half = if up { self.decay_up[0] } else { self.decay_down[0] };
                let d_full = if up { self.decay_up[1] } else { self.decay_down[1] };
                let inv_tau = if up { self.inv_tau[0] } else { self.inv_tau[1] };
                let gap = rotor[i][l] - rotor_ref[i][l];
                w_half[i][l] = rotor_ref[i][l] + gap * d_half;
                w_end[i][l] = rotor_ref[i][l] + gap * d_full;
                w_dot[0][i][l] = -gap * inv_tau;
                w_dot[1][i][l] = -(gap * d_half) * inv_tau;
                w_dot[2][i][l] = -(gap * d_full) * inv_tau;
            }
        }
        let tq0 = self.rotor_torque(rotor);
        let tqh = self.rotor_torque(&w_half);
        let tq1 = self.rotor_torque(&w_end);
        let (h0, hh, h1) = (self.rotor_momentum(rotor), self.rotor_momentum(&w_half), self.rotor_momentum(&w_end));
        let (hd0, hdh, hd1) =
            (self.rotor_momentum(&w_dot[0]), self.rotor_momentum(&w_dot[1]), self.rotor_momentum(&w_dot[2]));

        let h = self.dt;
        let o = *omega;
        let offset = |k: &[[f64; L]; 3], s: f64| -> [[f64; L]; 3] {
            std::array::from_fn(|a| std::array::from_fn(|l| o[a][l] + s * k[a][l]))
        };
        let k1 = self.omega_dot(&o, &tq0, &h0, &hd0);
        let k2 = self.omega_dot(&offset(&k1, 0.5 * h), &tqh, &hh, &hdh);
        let k3 = self.omega_dot(&offset(&k2, 0.5 * h), &tqh, &hh, &hdh);
        let k4 = self.omega_dot(&offset(&k3, h), &tq1, &h1, &hd1);
        let sixth = h / 6.0;
        for a in 0..3 {
            for l in 0..L {
                omega[a][l] = o[a][l] + sixth * (k1[a][l] + 2.0 * k2[a][l] + 2.0 * k3[a][l] + k4[a][l]);
            }
        }
        for i in 0..4 {
            for l in 0..L {
                rotor[i][l] = w_end[i][l].clamp(0.0, self.omega_max);
            }
        }
    }
}

/// Full rigid-body state of one quadcopter (reference model).
#[derive(Clone, Debug, PartialEq)]
pub struct RigidBodyState {
    /// Position of the centre of mass in the world NED frame, m.
    pub position_m: Vector3<f64>,
    /// Velocity in the world NED frame, m/s.
    pub velocity_m_s: Vector3<f64>,
    /// Attitude: rotation from body FRD to world NED.
    pub attitude: UnitQuaternion<f64>,
    /// Body rates (roll, pitch, yaw), rad/s.
    pub omega_rad_s: Vector3<f64>,
    /// Rotor speeds of motors 1..4, rad/s.
    pub rotor_rad_s: [f64; 4],
}

impl RigidBodyState {
    /// At rest at the origin, level, with every rotor at `rotor_rad_s`.
    pub fn at_rest(rotor_rad_s: f64) -> RigidBodyState {
        RigidBodyState {
            position_m: Vector3::zeros(),
            velocity_m_s: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            omega_rad_s: Vector3::zeros(),
            rotor_rad_s: [rotor_rad_s; 4],
        }
    }
}

/// The reference model: all 13 states with nalgebra, RK4 over the step.
#[derive(Clone, Debug)]
pub struct RigidBodyModel {
    /// Physics section the model was built from.
    sim: SimConfig,
}

/// Time derivative of (position, velocity, attitude quaternion, body rate).
type Derivative = (Vector3<f64>, Vector3<f64>, Quaternion<f64>, Vector3<f64>);

impl RigidBodyModel {
    /// A model of the `[sim]` section.
    pub fn new(sim: &SimConfig) -> RigidBodyModel {
        RigidBodyModel { sim: sim.clone() }
    }

    /// Body torque and body-frame force (thrust plus rotor drag) at rotor
    /// speeds `w` and body-frame air velocity `v_body`.
    pub fn rotor_wrench(&self, w: &[f64; 4], v_body: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let a = &self.sim.airframe;
        let mut torque = Vector3::zeros();
        let mut force = Vector3::zeros();
        let v_plane = Vector3::new(v_body.x, v_body.y, 0.0);
        for i in 0..4 {
            let thrust = a.thrust_coefficient_n_s2_per_rad2 * w[i] * w[i];
            let f = Vector3::new(0.0, 0.0, -thrust);
            let r = Vector3::new(a.rotor_positions_m[i][0], a.rotor_positions_m[i][1], 0.0);
            torque += r.cross(&f);
            torque.z += -a.rotor_spin[i].axis_z() * a.moment_constant_m * thrust;
            force += f;
            if self.sim.mode == SimMode::Free {
                // PX4 gazebo_motor_model: drag ∝ rotor speed, against the
                // in-plane air velocity.
                force -= v_plane * (w[i].abs() * a.rotor_drag_coefficient);
            }
        }
        (torque, force)
    }

    /// Rotor speeds `t` seconds into a step that started at `w0` with
    /// references `w_ref`, and their time derivatives.
    fn rotors_at(&self, w0: &[f64; 4], w_ref: &[f64; 4], t: f64) -> ([f64; 4], [f64; 4]) {
        let a = &self.sim.airframe;
        let w = std::array::from_fn(|i| rotor_speed_after(a, w0[i], w_ref[i], t));
        let w_dot = std::array::from_fn(|i| {
            let tau = if w_ref[i] > w0[i] { a.motor_time_constant_up_s } else { a.motor_time_constant_down_s };
            -(w0[i] - w_ref[i]) / tau * (-t / tau).exp()
        });
        (w, w_dot)
    }

    fn derivative(&self, s: &RigidBodyState, w: &[f64; 4], w_dot: &[f64; 4]) -> Derivative {
        let a = &self.sim.airframe;
        let j = Vector3::from(a.inertia_kg_m2);
        let v_body = s.attitude.inverse_transform_vector(&s.velocity_m_s);
        let (mut torque, force_body) = self.rotor_wrench(w, &v_body);
        if self.sim.rotor_inertia_reaction {
            let spin =
                |v: &[f64; 4]| -> f64 { (0..4).map(|i| a.rotor_inertia_kg_m2 * a.rotor_spin[i].axis_z() * v[i]).sum() };
            let h_r = Vector3::new(0.0, 0.0, spin(w));
            torque -= s.omega_rad_s.cross(&h_r) + Vector3::new(0.0, 0.0, spin(w_dot));
        }
        let j_omega = j.component_mul(&s.omega_rad_s);
        let omega_dot = (torque - s.omega_rad_s.cross(&j_omega)).component_div(&j);
        let q = s.attitude.quaternion();
        let q_dot = q * Quaternion::from_imag(s.omega_rad_s) * 0.5;
        let (p_dot, v_dot) = match self.sim.mode {
            SimMode::Rig => (Vector3::zeros(), Vector3::zeros()),
            SimMode::Free => {
                let g = Vector3::new(0.0, 0.0, self.sim.gravity_m_s2);
                (s.velocity_m_s, s.attitude.transform_vector(&force_body) / a.mass_kg + g)
            }
        };
        (p_dot, v_dot, q_dot, omega_dot)
    }

    fn offset(s: &RigidBodyState, d: &Derivative, h: f64) -> RigidBodyState {
        let q = s.attitude.quaternion() + d.2 * h;
        RigidBodyState {
            position_m: s.position_m + d.0 * h,
            velocity_m_s: s.velocity_m_s + d.1 * h,
            // Stages use the unnormalised quaternion's direction; the final
            // result is renormalised once.
            attitude: UnitQuaternion::new_normalize(q),
            omega_rad_s: s.omega_rad_s + d.3 * h,
            rotor_rad_s: s.rotor_rad_s,
        }
    }

    /// Advances `state` by one step of `h` seconds with rotor references
    /// `w_ref` (rad/s) held over the step.
    pub fn step(&self, state: &mut RigidBodyState, w_ref: &[f64; 4], h: f64) {
        let w0 = state.rotor_rad_s;
        let (wa, wda) = self.rotors_at(&w0, w_ref, 0.0);
        let (wb, wdb) = self.rotors_at(&w0, w_ref, 0.5 * h);
        let (wc, wdc) = self.rotors_at(&w0, w_ref, h);
        let k1 = self.derivative(state, &wa, &wda);
        let k2 = self.derivative(&Self::offset(state, &k1, 0.5 * h), &wb, &wdb);
        let k3 = self.derivative(&Self::offset(state, &k2, 0.5 * h), &wb, &wdb);
        let k4 = self.derivative(&Self::offset(state, &k3, h), &wc, &wdc);
        let sixth = h / 6.0;
        state.position_m += (k1.0 + k2.0 * 2.0 + k3.0 * 2.0 + k4.0) * sixth;
        state.velocity_m_s += (k1.1 + k2.1 * 2.0 + k3.1 * 2.0 + k4.1) * sixth;
        let q = state.attitude.quaternion() + (k1.2 + k2.2 * 2.0 + k3.2 * 2.0 + k4.2) * sixth;
        state.attitude = UnitQuaternion::new_normalize(q);
        state.omega_rad_s += (k1.3 + k2.3 * 2.0 + k3.3 * 2.0 + k4.3) * sixth;
        let w_max = self.sim.airframe.max_rotor_speed_rad_s;
        state.rotor_rad_s = wc.map(|w| w.clamp(0.0, w_max));
    }
}

/// Rotational kinetic energy `½ ΩᵀJΩ`, J.
pub fn rotational_energy_j(inertia: &[f64; 3], omega: &[f64; 3]) -> f64 {
    0.5 * (0..3).map(|a| inertia[a] * omega[a] * omega[a]).sum::<f64>()
}

/// Magnitude of the body angular momentum `|JΩ|`, kg·m²/s.
pub fn angular_momentum_norm(inertia: &[f64; 3], omega: &[f64; 3]) -> f64 {
    (0..3).map(|a| (inertia[a] * omega[a]).powi(2)).sum::<f64>().sqrt()
}

/// Advances an attitude quaternion `[w, x, y, z]` (body → world) by a body
/// rate held over `h` seconds: `q ← q ⊗ exp(Ω h / 2)`, renormalised. Exact
/// for a constant rate; the sine and cosine use their Taylor series to the
/// 6th order, accurate to 1e-15 for the rotation angles of one 1 ms step.
#[inline(always)]
pub fn rotate_attitude(q: &mut [f64; 4], omega: [f64; 3], h: f64) {
    let half = [0.5 * h * omega[0], 0.5 * h * omega[1], 0.5 * h * omega[2]];
    let x2 = half[0] * half[0] + half[1] * half[1] + half[2] * half[2];
    // cos(x) and sin(x)/x for x = |Ω| h / 2.
    let c = 1.0 - x2 / 2.0 * (1.0 - x2 / 12.0 * (1.0 - x2 / 30.0));
    let s = 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0));
    let d = [c, s * half[0], s * half[1], s * half[2]];
    let [w, x, y, z] = *q;
    let r = [
        w * d[0] - x * d[1] - y * d[2] - z * d[3],
        w * d[1] + x * d[0] + y * d[3] - z * d[2],
        w * d[2] - x * d[3] + y * d[0] + z * d[1],
        w * d[3] + x * d[2] - y * d[1] + z * d[0],
    ];
    let inv = 1.0 / (r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]).sqrt();
    *q = r.map(|v| v * inv);
}

#[cfg(test)]
mod tests;
