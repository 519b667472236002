//! The exported model: a checkpoint's deterministic policy as plain layers,
//! its normaliser and its observation layout, which the ONNX (`onnx`) and
//! C (`c`) writers read.
//!
//! A recurrent policy (`ppo.recurrent = "gru"`) is the same model with a
//! [`GruLayer`] in front of the MLP: the GRU's output alone, with no
//! activation after it, is the MLP's input (`common/src/nn/policy.rs`), and
//! it is also the state the next step starts from. eeac's evaluator
//! (`PolicyController` in `common/src/agent.rs`) starts every episode from
//! a zero state and carries the state from step to step; an exported model
//! therefore takes the state as an input and returns the next one, and its
//! caller zeroes it at the start of each episode.
//!
//! A residual policy (`residual.enabled`) is the same model with a
//! [`ResidualPid`] beside the network: the duty the simulator applies is
//! that PID's mixed duty plus the network's output, clipped to [0, 1]
//! (`add_residual_pid` in `common/src/env.rs`). The PID steps exactly as
//! `common/src/pid.rs` steps it: in `f64`, on the observed rate error
//! `obs[0:3]` and the measured rate `target − obs[0:3]`, with the target
//! in force, and its duty rounded to `f32` before the network's `f32`
//! output is added. Its state (the integrators, the previous measured
//! rate and whether there is one) is an input and an output of an
//! exported model, as a GRU's is, in the layout of [`PID_STATE_DIM`].

use anyhow::{Result, bail};
use eeac_common::agent::Agent;
use eeac_common::checkpoint::Checkpoint;
use eeac_common::nn::{Head, SIGMOID_PREACT_LIMIT};
use eeac_common::obs_norm;
use eeac_common::observation::{BASE_OBS_DIM, ObsConfig};
use eeac_common::pid::PidGains;

/// One affine layer of the policy MLP.
#[derive(Clone, Debug, PartialEq)]
pub struct Layer {
    /// Inputs.
    pub n_in: usize,
    /// Outputs.
    pub n_out: usize,
    /// Weights, row-major `[out][in]`.
    pub weight: Vec<f32>,
    /// Biases, `[out]`.
    pub bias: Vec<f32>,
}

/// The recurrent input layer of a GRU policy, in the checkpoint's layout
/// (PyTorch's `nn.GRU`, `common/src/nn/gru.rs`): gate blocks `r`, `z`, `n`
/// from the top, the reset gate applied after the recurrent product.
#[derive(Clone, Debug, PartialEq)]
pub struct GruLayer {
    /// Inputs: the observation values the policy reads.
    pub n_in: usize,
    /// Units, and so values of the state `h`.
    pub hidden: usize,
    /// Input weights `W_ih`, row-major `[3H][in]`.
    pub w_ih: Vec<f32>,
    /// Recurrent weights `W_hh`, row-major `[3H][H]`.
    pub w_hh: Vec<f32>,
    /// Input biases `b_ih`, `[3H]`.
    pub b_ih: Vec<f32>,
    /// Recurrent biases `b_hh`, `[3H]`.
    pub b_hh: Vec<f32>,
}

impl GruLayer {
    /// Parameters: `3H · (in + H + 2)`.
    pub fn num_params(&self) -> usize {
        self.w_ih.len() + self.w_hh.len() + self.b_ih.len() + self.b_hh.len()
    }
}

/// Gate `g` (0 `r`, 1 `z`, 2 `n`) of a GRU tensor whose gate blocks of
/// `block` values each are stacked `r`, `z`, `n`.
pub fn gate_block(values: &[f32], g: usize, block: usize) -> &[f32] {
    &values[g * block..(g + 1) * block]
}

/// The observation normalisation in force, as eeac's controller applies
/// it: `x = clip((o − mean) · inv_std, −clip, clip)` in `f32`.
#[derive(Clone, Debug, PartialEq)]
pub struct Norm {
    /// Running mean, rounded to `f32`.
    pub mean: Vec<f32>,
    /// `1 / sqrt(var + 1e-8)`, computed in `f64` and rounded to `f32`.
    pub inv_std: Vec<f32>,
    /// Normalised values are clipped to ±this.
    pub clip: f32,
}

/// Values of a residual PID's state (`pid_in`, `pid_out`), all `f64`:
/// `[0:3]` the integral of the rate error per axis, deg (the controller's
/// integrator); `[3:6]` the measured rate of the previous step per axis,
/// deg/s (the derivative's memory); `[6]` 1 once a step has been taken, 0
/// at the start of an episode (no derivative at the first step). All zeros
/// is the state of a reset controller.
pub const PID_STATE_DIM: usize = 7;

/// The PID a residual policy's action is added to (`[residual]`), with the
/// run's `residual.throttle` as its base duty.
#[derive(Clone, Debug, PartialEq)]
pub struct ResidualPid {
    /// Gains, output scale, base duty, integral limit and command limit.
    pub gains: PidGains,
}

impl ResidualPid {
    /// Degrees per radian as `f64::to_degrees` multiplies by (180/π rounded
    /// to `f64`), which turns the rates into the gains' deg/s.
    pub const DEG_PER_RAD: f64 = 180.0 / std::f64::consts::PI;

    /// Term `term` (0 P, 1 I, 2 D) of each axis, roll, pitch, yaw.
    pub fn gain(&self, term: usize) -> [f64; 3] {
        std::array::from_fn(|a| self.gains.axis(a)[term])
    }

    /// Per axis, the bound of the integral of the error, deg, as the
    /// controller clamps it ([`PidGains::integral_bound_deg`]).
    pub fn integral_bound_deg(&self) -> [f64; 3] {
        self.gains.integral_bound_deg()
    }

    /// What the PID is and does, one paragraph.
    pub fn describe(&self) -> String {
        let g = &self.gains;
        let limit = match g.command_limit {
            None => "no command limit but the mixer's".to_owned(),
            Some(l) => format!(
                "each axis command cut to +-{l:?} duty (roll, pitch, yaw) before the mixer, a cut step counting as \
                 saturated"
            ),
        };
        format!(
            "PID '{}' on rates in deg/s, P, I, D roll {:?}, pitch {:?}, yaw {:?}, output scale {:?} duty per unit, \
             base duty {:?}, each integral term within +-{:?} duty; the derivative on the measured rate target - \
             obs[0:3] (none at an episode's first step); {limit}; mixed around the base duty as the simulator \
             mixes it (roll and pitch kept before yaw, then the throttle shifted into [0, 1]); while the mixer \
             saturates or a command is cut, every integrator keeps its value where integrating would grow it; \
             computed in float64 and its duty rounded to float32",
            g.name, g.roll, g.pitch, g.yaw, g.output_scale, g.throttle, g.integral_limit
        )
    }
}

/// Everything an exported model is made of.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyModel {
    /// How the last layer's output becomes the duty.
    pub head: Head,
    /// The observation layout the policy was trained with.
    pub obs: ObsConfig,
    /// The control period the policy was trained at (the simulator step), s;
    /// the error integral of the observation integrates over it.
    pub dt_s: f64,
    /// The airframe's motor time constants, rising and falling, s: the
    /// duty residual of the observation inverts the rotor lag with them.
    pub motor_time_constants_s: [f64; 2],
    /// The recurrent input layer, if the policy is recurrent; the MLP then
    /// takes its output.
    pub gru: Option<GruLayer>,
    /// The MLP, input first; every layer but the last is followed by tanh.
    pub layers: Vec<Layer>,
    /// The PID whose duty the network's output is added to, if the policy
    /// is a residual one.
    pub residual: Option<ResidualPid>,
    /// The normalisation, if the run normalised observations.
    pub norm: Option<Norm>,
    /// Environment steps the checkpoint had trained.
    pub step: u64,
    /// Its policy version.
    pub policy_version: u64,
    /// Its run id.
    pub run_id: String,
    /// Its tensor digest (`tensors_sha256`), which identifies it exactly.
    pub tensors_sha256: String,
    /// File name of the checkpoint.
    pub source: String,
}

impl PolicyModel {
    /// The model of a verified checkpoint whose file is called `source`.
    pub fn from_checkpoint(checkpoint: &Checkpoint, source: &str) -> Result<PolicyModel> {
        let (agent, config) = Agent::from_checkpoint(checkpoint)?;
        let mlp = agent.policy.mlp();
        let params = agent.policy.params();
        let mut layers: Vec<Layer> = (0..mlp.num_layers())
            .map(|l| {
                let (w, b) = mlp.layer_ranges(l);
                Layer {
                    n_in: mlp.sizes()[l],
                    n_out: mlp.sizes()[l + 1],
                    weight: params[w].to_vec(),
                    bias: params[b].to_vec(),
                }
            })
            .collect();
        let mut gru = agent.policy.gru().map(|g| {
            let (p, r) = (&params[agent.policy.gru_range()], g.ranges());
            GruLayer {
                n_in: g.input_dim(),
                hidden: g.hidden_dim(),
                w_ih: p[r.w_ih].to_vec(),
                w_hh: p[r.w_hh].to_vec(),
                b_ih: p[r.b_ih].to_vec(),
                b_hh: p[r.b_hh].to_vec(),
            }
        });
        // The same coefficients `PolicyController` multiplies by.
        let mut norm = agent.obs_norm.enabled.then(|| {
            let (mean, inv_std) = agent.obs_norm.coefficients();
            Norm { mean, inv_std, clip: obs_norm::CLIP as f32 }
        });
        // Critic-only inputs (the actuator noise state) are not the policy's:
        // its weights on them are held at zero, so leaving them out computes
        // the same duty, and a flight controller could not supply them. The
        // weights on the observation are the GRU's `W_ih` in a recurrent
        // policy, the first layer's otherwise.
        let width = config.obs.policy_inputs().end;
        let (weight, n_in) = match gru.as_mut() {
            Some(g) => (&mut g.w_ih, &mut g.n_in),
            None => {
                let first = &mut layers[0];
                (&mut first.weight, &mut first.n_in)
            }
        };
        if width < *n_in {
            let dropped = weight.chunks(*n_in).flat_map(|row| &row[width..]);
            if dropped.clone().any(|w| *w != 0.0) {
                bail!("the policy has non-zero weights on the critic-only inputs: it cannot be exported without them");
            }
            *weight = weight.chunks(*n_in).flat_map(|row| row[..width].to_vec()).collect();
            *n_in = width;
            if let Some(n) = norm.as_mut() {
                n.mean.truncate(width);
                n.inv_std.truncate(width);
            }
        }
        Ok(PolicyModel {
            head: agent.policy.head(),
            obs: config.obs.clone(),
            dt_s: config.sim.dt_s,
            motor_time_constants_s: [
                config.sim.airframe.motor_time_constant_up_s,
                config.sim.airframe.motor_time_constant_down_s,
            ],
            gru,
            layers,
            residual: config.residual.pid().map(|gains| ResidualPid { gains }),
            norm,
            step: checkpoint.meta.step,
            policy_version: checkpoint.meta.policy_version,
            run_id: checkpoint.meta.run_id.clone(),
            tensors_sha256: checkpoint.digest(),
            source: source.to_owned(),
        })
    }

    /// Values of the observation the model takes.
    pub fn obs_dim(&self) -> usize {
        self.gru.as_ref().map_or(self.layers[0].n_in, |g| g.n_in)
    }

    /// Values of the recurrent state the model takes and returns (`h_in`,
    /// `h_out`): the GRU's units, 0 for a feed-forward policy.
    pub fn state_dim(&self) -> usize {
        self.gru.as_ref().map_or(0, |g| g.hidden)
    }

    /// Whether the observation holds more than the paper's 7 values, which
    /// the caller builds from what it kept of earlier steps.
    pub fn has_obs_extensions(&self) -> bool {
        self.obs_dim() > BASE_OBS_DIM
    }

    /// Values of the residual PID's state the model takes and returns
    /// (`pid_in`, `pid_out`): [`PID_STATE_DIM`], 0 for a policy without one.
    pub fn pid_state_dim(&self) -> usize {
        if self.residual.is_some() { PID_STATE_DIM } else { 0 }
    }

    /// Whether the caller keeps state between calls: the observation's
    /// extensions, or a recurrent policy's state or a residual PID's, which
    /// are inputs and outputs of every call and which the caller zeroes at
    /// the start of each episode.
    pub fn has_state(&self) -> bool {
        self.has_obs_extensions() || self.gru.is_some() || self.residual.is_some()
    }

    /// The sigmoid head's pre-activation clamp, if the head is the sigmoid.
    pub fn sigmoid_limit(&self) -> Option<f32> {
        (self.head == Head::Sigmoid).then_some(SIGMOID_PREACT_LIMIT as f32)
    }

    /// Parameters of the network (weights and biases, the GRU's included).
    pub fn num_params(&self) -> usize {
        let gru = self.gru.as_ref().map_or(0, GruLayer::num_params);
        gru + self.layers.iter().map(|l| l.weight.len() + l.bias.len()).sum::<usize>()
    }

    /// Floating-point operations of one call: a multiply and an add per
    /// weight, a subtract and a multiply per normalised input, an add and a
    /// divide per sigmoid; the transcendental calls are counted apart:
    /// `(flops, tanh calls, exp calls)`.
    ///
    /// A GRU unit adds, besides its weights, an add per gate for the sum
    /// of the input and recurrent projections (`r`, `z`), a multiply and an
    /// add for `n`'s `a_in + r · (W_hn h + b_hn)`, two sigmoids, and a
    /// subtract, two multiplies and an add for `(1 − z) · n + z · h`: 12
    /// operations, two `exp` calls and one `tanh`.
    pub fn flops(&self) -> (usize, usize, usize) {
        let mac: usize = self.layers.iter().map(|l| 2 * l.n_in * l.n_out).sum();
        let norm = if self.norm.is_some() { 2 * self.obs_dim() } else { 0 };
        let sigmoid = if self.head == Head::Sigmoid { 2 * 4 } else { 0 };
        let hidden: usize = self.layers[..self.layers.len() - 1].iter().map(|l| l.n_out).sum();
        let exp = if self.head == Head::Sigmoid { 4 } else { 0 };
        let (gru_flops, gru_tanh, gru_exp) = match &self.gru {
            None => (0, 0, 0),
            Some(g) => (2 * 3 * g.hidden * (g.n_in + g.hidden) + 12 * g.hidden, g.hidden, 2 * g.hidden),
        };
        (mac + norm + sigmoid + gru_flops, hidden + gru_tanh, exp + gru_exp)
    }

    /// What the recurrent state is and what the caller does with it, one
    /// line; `None` for a feed-forward policy.
    pub fn state_layout(&self) -> Option<String> {
        let h = self.gru.as_ref()?.hidden;
        Some(format!(
            "h_in[0:{h}], h_out[0:{h}]: the GRU's state, {h} values (input and output of every call): h_in is 0 at \
             the first step of an episode, which the caller zeroes at every episode start, then the h_out this \
             model returned at the previous step"
        ))
    }

    /// What a residual model's target input is, one line; `None` for a
    /// policy without a residual PID.
    pub fn target_layout(&self) -> Option<String> {
        self.residual.as_ref()?;
        Some(
            "target[0:3]: the target body rate in force, roll, pitch, yaw (rad/s, body frame FRD, float64), of which \
             obs[0:3] is the error target - gyro; the PID's derivative acts on the measured rate target - obs[0:3]"
                .to_owned(),
        )
    }

    /// What a residual model's PID state is and what the caller does with
    /// it, one line; `None` for a policy without a residual PID.
    pub fn pid_state_layout(&self) -> Option<String> {
        self.residual.as_ref()?;
        let n = PID_STATE_DIM;
        Some(format!(
            "pid_in[0:{n}], pid_out[0:{n}]: the residual PID's state, {n} values, float64 (input and output of every \
             call): [0:3] the integral of the rate error, deg, per axis, [3:6] the measured rate of the previous \
             step, deg/s, per axis, [6] 1 once a step has been taken; pid_in is 0 at the first step of an episode, \
             which the caller zeroes at every episode start, then the pid_out this model returned at the previous \
             step"
        ))
    }

    /// The observation layout, one line per slice, with what the caller
    /// keeps between calls.
    pub fn obs_layout(&self) -> String {
        let o = &self.obs;
        let mut lines = vec![
            "obs[0:3]: rate error target - gyro, roll, pitch, yaw (rad/s, body frame FRD)".to_owned(),
            "obs[3:7]: rotor speed / omega_max, motors 1 front-left, 2 front-right, 3 rear-right, 4 rear-left"
                .to_owned(),
        ];
        if let Some(at) = o.integral_at() {
            let band = match o.integral_band_rad_s {
                None => String::new(),
                Some(b) => format!(", on each axis only while |obs[k]| <= {b} rad/s (otherwise it is kept)"),
            };
            lines.push(format!(
                "obs[{at}:{}]: error integral, rad: 0 at the first step of an episode, then each step \
                 integral = clamp(integral + obs[0:3] * {} s, -{lim}, {lim}) with this step's rate error{band}",
                at + 3,
                self.dt_s,
                lim = o.integral_limit_rad
            ));
        }
        if let Some(at) = o.previous_action_at() {
            lines.push(format!(
                "obs[{at}:{}]: the duty this model returned at the previous step (0 at the first step)",
                at + 4
            ));
        }
        if let Some(at) = o.measured_rate_at() {
            lines.push(format!(
                "obs[{at}:{}]: the gyro's body rate, roll, pitch, yaw (rad/s, body frame FRD): the reading obs[0:3] \
                 is taken from",
                at + 3
            ));
        }
        if let Some(at) = o.duty_residual_at() {
            let reach = |tau: f64| eeac_common::dynamics::lag_reach(self.dt_s, tau);
            lines.push(format!(
                "obs[{at}:{}]: duty residual per motor (0 at the first step): u - c, where c is the duty this model \
                 returned at the previous step clipped to [0, 1], and u = r0 + (r1 - r0) / k the duty that explains \
                 the rotor's move from r0 (the previous step's obs[3:7]) to r1 (this step's), with k = {} when \
                 r1 > r0 and {} otherwise (1 - exp(-dt/tau) for the motor time constants {} s rising, {} s \
                 falling)",
                at + 4,
                reach(self.motor_time_constants_s[0]),
                reach(self.motor_time_constants_s[1]),
                self.motor_time_constants_s[0],
                self.motor_time_constants_s[1],
            ));
        }
        if o.history > 0 {
            let at = o.history_at();
            lines.push(format!(
                "obs[{at}:{}]: obs[0:7] of the {} previous steps, newest first (copies of the first step's \
                 obs[0:7] at the start of an episode)",
                at + BASE_OBS_DIM * o.history,
                o.history
            ));
        }
        if o.critic_actuator_noise {
            lines.push(
                "(the run's critic-only actuator-noise inputs are not inputs of this model: the policy's weights on \
                 them are zero)"
                    .to_owned(),
            );
        }
        lines.join("\n")
    }

    /// One paragraph saying what the model is.
    pub fn describe(&self) -> String {
        let head = match self.head {
            Head::Sigmoid => "sigmoid head",
            Head::Linear => "linear head",
        };
        let provenance = format!(
            "eeac rate-controller policy from {} (run {}, step {}, policy version {}, tensors_sha256 {})",
            self.source, self.run_id, self.step, self.policy_version, self.tensors_sha256,
        );
        let rest = format!(
            "{}, observation normalisation {}, control period {} s.",
            head,
            if self.norm.is_some() { "baked in" } else { "off in this run" },
            self.dt_s
        );
        let text = match &self.gru {
            None => format!(
                "{provenance}: raw observation [N, {}] to the deterministic PWM duty [N, 4] in [0, 1]; {rest}",
                self.obs_dim()
            ),
            Some(g) => format!(
                "{provenance}: raw observation [N, {}] and recurrent state h_in [N, {h}] to the deterministic PWM \
                 duty [N, 4] in [0, 1] and the next state h_out [N, {h}]; the caller zeroes h_in at the start of \
                 each episode and passes back h_out at every later step; a GRU of {h} units (PyTorch's cell) \
                 before the MLP, {rest}",
                self.obs_dim(),
                h = g.hidden
            ),
        };
        match &self.residual {
            None => text,
            Some(pid) => format!(
                "{text} A residual policy: it also takes the target rate target [N, 3] and the PID's state pid_in \
                 [N, {n}] (both float64) and also gives the next state pid_out [N, {n}]; the caller zeroes pid_in at \
                 the start of each episode and passes back pid_out at every later step. The duty is clip(u + a, 0, \
                 1) per motor, u the PID's duty and a the network's output (its head's, not clipped), added in \
                 float32 as the simulator adds them. The {}.",
                pid.describe(),
                n = PID_STATE_DIM
            ),
        }
    }

    /// Key–value metadata of the source checkpoint and the model.
    pub fn metadata(&self) -> Vec<(&'static str, String)> {
        let mut meta = vec![
            ("eeac.source", self.source.clone()),
            ("eeac.run_id", self.run_id.clone()),
            ("eeac.step", self.step.to_string()),
            ("eeac.policy_version", self.policy_version.to_string()),
            ("eeac.tensors_sha256", self.tensors_sha256.clone()),
            (
                "eeac.head",
                match self.head {
                    Head::Sigmoid => "sigmoid",
                    Head::Linear => "linear",
                }
                .to_owned(),
            ),
            ("eeac.obs_dim", self.obs_dim().to_string()),
            ("eeac.obs_layout", self.obs_layout()),
            ("eeac.dt_s", self.dt_s.to_string()),
        ];
        if let Some(layout) = self.state_layout() {
            meta.push(("eeac.recurrent", "gru".to_owned()));
            meta.push(("eeac.state_dim", self.state_dim().to_string()));
            meta.push(("eeac.state_layout", layout));
        }
        if let (Some(pid), Some(target), Some(layout)) = (&self.residual, self.target_layout(), self.pid_state_layout())
        {
            meta.push(("eeac.residual", "pid".to_owned()));
            meta.push(("eeac.residual_pid", pid.describe()));
            meta.push(("eeac.target_layout", target));
            meta.push(("eeac.pid_state_dim", self.pid_state_dim().to_string()));
            meta.push(("eeac.pid_state_layout", layout));
        }
        meta
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small model with deterministic weights, with or without the
    /// normaliser and with the sigmoid or the linear head.
    pub(crate) fn model(norm: bool, sigmoid: bool) -> PolicyModel {
        let sizes = [7, 32, 32, 4];
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(l, w)| Layer {
                n_in: w[0],
                n_out: w[1],
                weight: (0..w[0] * w[1]).map(|k| ((k * 37 + l * 11) % 29) as f32 / 29.0 - 0.5).collect(),
                bias: (0..w[1]).map(|k| (k % 5) as f32 * 0.1 - 0.2).collect(),
            })
            .collect();
        PolicyModel {
            head: if sigmoid { Head::Sigmoid } else { Head::Linear },
            obs: ObsConfig::default(),
            dt_s: 0.001,
            motor_time_constants_s: [0.0125, 0.025],
            gru: None,
            layers,
            residual: None,
            norm: norm.then(|| Norm { mean: vec![0.1; 7], inv_std: vec![2.0; 7], clip: 10.0 }),
            step: 1234,
            policy_version: 5,
            run_id: "test-run".into(),
            tensors_sha256: "ab".repeat(32),
            source: "step-000001234.safetensors".into(),
        }
    }

    /// Deterministic values in [−scale, scale) for a tensor of `n`.
    fn values(n: usize, salt: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|k| (((k * 37 + salt * 11) % 29) as f32 / 29.0 - 0.5) * 2.0 * scale).collect()
    }

    /// [`model`] made recurrent: a GRU of `hidden` units on the 7 inputs,
    /// then the MLP `hidden` → 32 → 4, deterministic weights.
    pub(crate) fn gru_model(hidden: usize, norm: bool) -> PolicyModel {
        let mut m = model(norm, true);
        m.layers.remove(0);
        m.layers[0] = Layer { n_in: hidden, n_out: 32, weight: values(hidden * 32, 3, 0.5), bias: values(32, 4, 0.2) };
        let g3 = 3 * hidden;
        m.gru = Some(GruLayer {
            n_in: 7,
            hidden,
            w_ih: values(g3 * 7, 5, 0.6),
            w_hh: values(g3 * hidden, 6, 0.6),
            b_ih: values(g3, 7, 0.3),
            b_hh: values(g3, 8, 0.3),
        });
        m
    }

    /// One step of `m` in `f64`, written from the formulas of
    /// `common/src/nn/gru.rs` and `common/src/nn/policy.rs` rather than
    /// from the writers: the duty, and `h` advanced.
    fn reference_step(m: &PolicyModel, obs: &[f32], h: &mut [f64]) -> [f64; 4] {
        let mut x: Vec<f64> = obs[..m.obs_dim()].iter().map(|&o| f64::from(o)).collect();
        if let Some(n) = &m.norm {
            for (k, v) in x.iter_mut().enumerate() {
                let c = f64::from(n.clip);
                *v = ((*v - f64::from(n.mean[k])) * f64::from(n.inv_std[k])).clamp(-c, c);
            }
        }
        if let Some(g) = &m.gru {
            let dot = |w: &[f32], row: usize, v: &[f64]| -> f64 {
                w[row * v.len()..(row + 1) * v.len()].iter().zip(v).map(|(&w, &v)| f64::from(w) * v).sum()
            };
            let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
            let hd = g.hidden;
            let next: Vec<f64> = (0..hd)
                .map(|j| {
                    let gi = |gate: usize| dot(&g.w_ih, gate * hd + j, &x) + f64::from(g.b_ih[gate * hd + j]);
                    let gh = |gate: usize| dot(&g.w_hh, gate * hd + j, h) + f64::from(g.b_hh[gate * hd + j]);
                    let (r, z) = (sig(gi(0) + gh(0)), sig(gi(1) + gh(1)));
                    let n = (gi(2) + r * gh(2)).tanh();
                    (1.0 - z) * n + z * h[j]
                })
                .collect();
            h.copy_from_slice(&next);
            x = next;
        }
        let last = m.layers.len() - 1;
        for (l, layer) in m.layers.iter().enumerate() {
            x = (0..layer.n_out)
                .map(|j| {
                    let row = &layer.weight[j * layer.n_in..(j + 1) * layer.n_in];
                    let acc =
                        f64::from(layer.bias[j]) + row.iter().zip(&x).map(|(&w, &v)| f64::from(w) * v).sum::<f64>();
                    if l < last { acc.tanh() } else { acc }
                })
                .collect();
        }
        std::array::from_fn(|k| {
            let z = match m.sigmoid_limit() {
                Some(lim) => {
                    let z = x[k].clamp(-f64::from(lim), f64::from(lim));
                    1.0 / (1.0 + (-z).exp())
                }
                None => x[k],
            };
            z.clamp(0.0, 1.0)
        })
    }

    #[test]
    fn a_gru_model_counts_its_parameters_and_operations_by_hand() {
        let m = gru_model(8, true);
        // GRU 3·8·(7 + 8 + 2) = 408; MLP (8 + 1)·32 + (32 + 1)·4 = 420.
        assert_eq!(m.num_params(), 408 + 420);
        assert_eq!(m.num_params() + 4, eeac_common::nn::recurrent_policy_num_params(7, 8), "the policy less log_std");
        // GRU weights 2·24·(7 + 8) = 720 and 12 per unit = 96; MLP 2·(8·32 + 32·4) = 768; the normaliser 14;
        // the sigmoid head 8. tanh: 8 candidate states and 32 hidden units; exp: two gates of 8 and the head's 4.
        assert_eq!(m.flops(), (720 + 96 + 768 + 14 + 8, 8 + 32, 16 + 4));
        // The default 32 units (docs/guide/exporting.md): GRU 3·32·41 = 3936, MLP 33·32 + 33·4 = 1188;
        // GRU 2·96·39 + 12·32 = 7872, MLP 2·(32·32 + 32·4) = 2304.
        let wide = gru_model(32, true);
        assert_eq!(wide.num_params(), 3936 + 1188);
        assert_eq!(wide.flops(), (7872 + 2304 + 14 + 8, 64, 68));
        assert_eq!((m.obs_dim(), m.state_dim()), (7, 8));
        assert!(m.has_state() && !m.has_obs_extensions());
        let feed_forward = model(true, true);
        assert_eq!((feed_forward.state_dim(), feed_forward.state_layout()), (0, None));
        assert!(!feed_forward.has_state());
    }

    #[test]
    fn a_gru_model_says_its_state_is_an_input_and_an_output_zeroed_per_episode() {
        let m = gru_model(8, true);
        let layout = m.state_layout().expect("a recurrent model has a state layout");
        assert!(layout.starts_with("h_in[0:8], h_out[0:8]: the GRU's state, 8 values"), "{layout}");
        assert!(layout.contains("0 at the first step of an episode") && layout.contains("previous step"), "{layout}");
        let text = m.describe();
        assert!(text.contains("recurrent state h_in [N, 8]") && text.contains("next state h_out [N, 8]"), "{text}");
        assert!(text.contains("zeroes h_in at the start of each episode"), "{text}");
        let meta = m.metadata();
        for (key, want) in [("eeac.recurrent", "gru"), ("eeac.state_dim", "8"), ("eeac.state_layout", layout.as_str())]
        {
            assert!(meta.iter().any(|(k, v)| *k == key && v == want), "{key}: {meta:?}");
        }
        // A feed-forward model's description and metadata are as they were.
        let ff = model(true, true);
        assert!(!ff.describe().contains("h_in"));
        assert!(ff.metadata().iter().all(|(k, _)| !k.contains("state")));
    }

    /// The default configuration with a GRU of 6 units, on minibatches of
    /// two 25-step segments, with `obs`.
    fn recurrent_config(obs: ObsConfig) -> eeac_common::config::Config {
        let mut c = eeac_common::config::Config { obs, ..Default::default() };
        c.ppo.recurrent = eeac_common::train::Recurrent::Gru;
        c.ppo.gru_hidden = 6;
        c.ppo.minibatch_size = 50;
        c
    }

    /// The model of `agent` (trained in `config`) as a checkpoint of step 9
    /// makes it, the way `eeac export` reads one.
    fn exported(agent: &Agent, config: &eeac_common::config::Config) -> Result<PolicyModel> {
        let meta = eeac_common::checkpoint::CheckpointMeta {
            step: 9,
            policy_version: 3,
            updates: 3,
            run_id: "r".into(),
            config_toml: config.to_toml_string(),
        };
        PolicyModel::from_checkpoint(&agent.to_checkpoint(meta), "step-000000009.safetensors")
    }

    #[test]
    fn a_recurrent_checkpoint_becomes_a_model_that_steps_as_eeac_does() {
        use eeac_common::eval::Controller;
        // With a critic-only input: the model drops its columns of W_ih.
        let config = recurrent_config(ObsConfig { critic_actuator_noise: true, ..Default::default() });
        let mut agent = Agent::new(&config);
        // Weights large enough that every gate matters, the critic-only
        // columns kept at zero as training keeps them.
        let gru_range = agent.policy.gru_range();
        for (k, p) in agent.policy.params_mut()[gru_range].iter_mut().enumerate() {
            *p = ((k * 7919 % 101) as f32 / 101.0 - 0.5) * 1.5;
        }
        agent.policy.blind_inputs(config.obs.critic_inputs());
        for i in 0..40 {
            let o: Vec<f32> = (0..11).map(|k| ((i * 11 + k) as f32 * 0.37).sin()).collect();
            agent.obs_norm.stats.push(&o);
        }
        let m = exported(&agent, &config).expect("a recurrent policy exports");
        let g = m.gru.as_ref().expect("the model keeps the GRU");
        assert_eq!((g.n_in, g.hidden, g.w_ih.len(), g.w_hh.len(), g.b_ih.len()), (7, 6, 18 * 7, 18 * 6, 18));
        assert_eq!((m.obs_dim(), m.state_dim(), m.layers.len(), m.layers[0].n_in), (7, 6, 2, 6));
        assert_eq!(m.norm.as_ref().map(|n| n.mean.len()), Some(7));
        // An episode of eeac's controller and of the model from a zero state.
        let mut controller = eeac_common::agent::PolicyController::new(&agent);
        controller.reset();
        let mut h = vec![0.0; 6];
        let mut worst = 0.0f64;
        for t in 0..50 {
            let obs: Vec<f32> = (0..11).map(|k| ((t * 5 + k) as f32 * 0.71).sin() * 2.0).collect();
            let want = controller.act(&obs, [0.0; 3]);
            let got = reference_step(&m, &obs, &mut h);
            for k in 0..4 {
                worst = worst.max((got[k] - f64::from(want[k])).abs());
            }
            for (a, b) in h.iter().zip(controller.state()) {
                worst = worst.max((a - f64::from(*b)).abs());
            }
        }
        // f32 against f64 arithmetic: a few ulps, carried through the steps.
        assert!(worst < 1e-5, "the model and eeac's controller differ by {worst}");
        assert!(h.iter().any(|v| v.abs() > 0.1), "the state stayed near zero: {h:?}");
    }

    /// The PID of the `best` preset (`configs/best.toml`): command-limited
    /// per axis, at base duty 0.30.
    pub(crate) fn best_pid() -> ResidualPid {
        let best = eeac_common::config::Config::preset("best").expect("the best preset loads");
        ResidualPid { gains: best.residual.pid().expect("best is a residual policy") }
    }

    /// [`model`] as a residual policy on `pid`, with a linear head (a
    /// correction may be negative).
    pub(crate) fn residual_model(pid: ResidualPid) -> PolicyModel {
        PolicyModel { residual: Some(pid), ..model(true, false) }
    }

    /// Which parts of the PID one step used, to show that a loop used them
    /// all.
    #[derive(Default)]
    struct Used {
        /// Steps where a command limit cut an axis.
        limited: usize,
        /// Steps where an integrator was held.
        held: usize,
        /// Steps where roll and pitch alone spanned the duty range.
        scaled: usize,
        /// Steps where the mixer bisected yaw.
        bisected: usize,
        /// Steps where the throttle was shifted.
        shifted: usize,
    }

    /// One step of `pid` from `state` (layout [`PID_STATE_DIM`]) as the
    /// writers compute it: the clamps as a `max` then a `min`, the
    /// derivative and every branch of the mixer computed and one chosen;
    /// the duty, with what was used counted in `used`.
    fn pid_step(
        pid: &ResidualPid,
        dt_s: f64,
        obs: &[f32],
        target: [f64; 3],
        state: &mut [f64; PID_STATE_DIM],
        used: &mut Used,
    ) -> [f32; 4] {
        let g = &pid.gains;
        let deg = ResidualPid::DEG_PER_RAD;
        let (kp, ki, kd, bound) = (pid.gain(0), pid.gain(1), pid.gain(2), pid.integral_bound_deg());
        let (mut e, mut measured, mut candidate, mut axis) = ([0.0; 3], [0.0; 3], [0.0; 3], [0.0f64; 3]);
        for a in 0..3 {
            let error = f64::from(obs[a]);
            e[a] = error * deg;
            measured[a] = (target[a] - error) * deg;
            let slope = (measured[a] - state[3 + a]) / dt_s;
            let rate_of_change = if state[6] != 0.0 { slope } else { 0.0 };
            candidate[a] = (state[a] + e[a] * dt_s).max(-bound[a]).min(bound[a]);
            axis[a] = (e[a] * kp[a] + candidate[a] * ki[a] - rate_of_change * kd[a]) * g.output_scale;
        }
        let mut limited = false;
        if let Some(limit) = g.command_limit {
            limited = (0..3).any(|a| axis[a].abs() > limit[a]);
            axis = std::array::from_fn(|a| axis[a].max(-limit[a]).min(limit[a]));
        }
        let m = eeac_common::pid::MIXER;
        let roll_pitch: [f64; 4] = std::array::from_fn(|i| axis[0] * m[i][0] + axis[1] * m[i][1]);
        let with_yaw = |k: f64| -> [f64; 4] { std::array::from_fn(|i| roll_pitch[i] + k * m[i][2] * axis[2]) };
        let hi = |d: &[f64; 4]| d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lo = |d: &[f64; 4]| d.iter().copied().fold(f64::INFINITY, f64::min);
        let whole: [f64; 4] = std::array::from_fn(|i| roll_pitch[i] + axis[2] * m[i][2]);
        let too_wide = hi(&whole) - lo(&whole) > 1.0;
        let rp_spread = hi(&roll_pitch) - lo(&roll_pitch);
        let scaled = roll_pitch.map(|v| (1.0 / rp_spread) * v);
        let (mut ok, mut too_much) = (0.0, 1.0);
        for _ in 0..40 {
            let k = 0.5 * (ok + too_much);
            let trial = with_yaw(k);
            if hi(&trial) - lo(&trial) <= 1.0 { ok = k } else { too_much = k }
        }
        let delta = match (too_wide, rp_spread >= 1.0) {
            (false, _) => whole,
            (true, true) => scaled,
            (true, false) => with_yaw(ok),
        };
        let throttle = g.throttle;
        let (lowest, highest) = (throttle + lo(&delta), throttle + hi(&delta));
        let shift = if lowest < 0.0 {
            -lowest
        } else if highest > 1.0 {
            1.0 - highest
        } else {
            0.0
        };
        let saturated = too_wide || shift != 0.0 || limited;
        let mut held = false;
        for a in 0..3 {
            let hold = saturated && candidate[a].abs() > state[a].abs();
            held |= hold;
            if !hold {
                state[a] = candidate[a];
            }
            state[3 + a] = measured[a];
        }
        state[6] = 1.0;
        used.limited += usize::from(limited);
        used.held += usize::from(held);
        used.scaled += usize::from(too_wide && rp_spread >= 1.0);
        used.bisected += usize::from(too_wide && rp_spread < 1.0);
        used.shifted += usize::from(shift != 0.0);
        delta.map(|d| ((throttle + shift) + d).clamp(0.0, 1.0) as f32)
    }

    #[test]
    fn the_model_pid_steps_as_common_s_pid_bit_for_bit() {
        use eeac_common::config::Config;
        use eeac_common::pid::{PidController, PidGains, ResidualConfig};
        // The reference loop: the environment flown by its own residual PID
        // (a zero correction) on the step suite, two episodes each, for the
        // best preset's command-limited PID and for the `iris` PID at base
        // duty 0.3 without a limit (whose roll and pitch alone can span
        // the duty range).
        let mut best = Config::preset("best").expect("best");
        // Without the training's actuator noise, so the applied duty is the
        // commanded one.
        best.actuator_noise.enabled = false;
        let iris = ResidualConfig { enabled: true, gains: PidGains::iris(), throttle: 0.3 };
        let mut plain = Config { residual: iris, ..best.clone() };
        let mut used = Used::default();
        for config in [&mut best, &mut plain] {
            config.task.suite = eeac_common::task::Suite::Step;
            let pid = ResidualPid { gains: config.residual.pid().expect("residual") };
            let dt = config.sim.dt_s;
            let mut common = PidController::new(pid.gains.clone(), dt);
            for episode in 0..2 {
                let mut env = eeac_common::env::Env::new(config, 40 + episode);
                let mut obs = env.observation().to_vec();
                // A new episode: eeac resets its PID, the caller zeroes the state.
                common.reset();
                let mut state = [0.0; PID_STATE_DIM];
                for _ in 0..env.episode_steps() {
                    let target = env.target_rad_s();
                    let want = common.update_from_observation(&obs, target);
                    let got = pid_step(&pid, dt, &obs, target, &mut state, &mut used);
                    assert_eq!(got.map(f32::to_bits), want.map(f32::to_bits), "{got:?} against {want:?}");
                    let step = env.step([0.0; 4]).expect("finite");
                    // The environment's PID is the same: a zero correction flies its duty.
                    for (applied, duty) in step.info.applied_action.iter().zip(want) {
                        assert!((applied - f64::from(duty)).abs() < 1e-12, "{applied} against {duty}");
                    }
                    obs = step.obs;
                }
            }
        }
        // Every part of the PID was used: command cuts, held integrators,
        // both cuts of the mixer and its throttle shift.
        for (part, n) in [
            ("command cut", used.limited),
            ("held integrator", used.held),
            ("roll and pitch scaled", used.scaled),
            ("yaw bisected", used.bisected),
            ("throttle shifted", used.shifted),
        ] {
            assert!(n > 10, "{part}: {n} steps");
        }
    }

    #[test]
    fn a_residual_checkpoint_becomes_a_model_with_its_pid_and_says_what_the_caller_keeps() {
        let mut config = eeac_common::config::Config::preset("best").expect("best");
        config.run.total_steps = 1000;
        let agent = Agent::new(&config);
        let m = exported(&agent, &config).expect("a residual policy exports");
        let pid = m.residual.as_ref().expect("the model holds the PID");
        assert_eq!(Some(&pid.gains), config.residual.pid().as_ref());
        assert_eq!(pid.gains.throttle, 0.300969, "the residual's base duty");
        // best observes the 7 base values, the error integral and the gyro's rate.
        assert_eq!((m.pid_state_dim(), m.state_dim(), m.obs_dim()), (PID_STATE_DIM, 0, 13));
        assert!(m.has_state());
        let b = pid.integral_bound_deg();
        let want = [1472.263374, 2466.117294, 0.107336].map(|i| 13.547204 / (i * 0.001));
        assert_eq!(b, want);
        let layout = m.pid_state_layout().expect("a PID state");
        assert!(layout.starts_with("pid_in[0:7], pid_out[0:7]: the residual PID's state, 7 values"), "{layout}");
        assert!(layout.contains("0 at the first step of an episode"), "{layout}");
        let text = m.describe();
        assert!(text.contains("target [N, 3]") && text.contains("pid_out [N, 7]"), "{text}");
        assert!(
            text.contains("command cut to +-[0.24564691178542408, 0.24564691178542408, 0.7036406390118092]"),
            "{text}"
        );
        let meta = m.metadata();
        for key in ["eeac.residual", "eeac.residual_pid", "eeac.target_layout", "eeac.pid_state_layout"] {
            assert!(meta.iter().any(|(k, _)| *k == key), "{key}: {meta:?}");
        }
        assert!(meta.iter().any(|(k, v)| *k == "eeac.pid_state_dim" && v == "7"));
        // A policy without one says nothing of a PID.
        let plain = model(true, true);
        assert_eq!((plain.pid_state_dim(), plain.target_layout(), plain.pid_state_layout()), (0, None, None));
        assert!(plain.metadata().iter().all(|(k, _)| !k.contains("pid")) && !plain.describe().contains("PID"));
        assert_eq!(ResidualPid::DEG_PER_RAD, 1f64.to_degrees());
    }

    #[test]
    fn flops_count_each_weight_twice() {
        let m = model(true, true);
        assert_eq!(m.num_params(), 1444);
        assert_eq!(m.flops(), (2 * (7 * 32 + 32 * 32 + 32 * 4) + 2 * 7 + 8, 64, 4));
    }

    #[test]
    fn the_layout_says_what_the_caller_keeps() {
        let mut m = model(true, true);
        assert!(!m.has_state());
        m.obs = ObsConfig { error_integral: true, previous_action: true, history: 2, ..Default::default() };
        let layout = m.obs_layout();
        assert!(layout.contains("obs[7:10]: error integral") && layout.contains("0.001 s"), "{layout}");
        assert!(layout.contains("obs[10:14]: the duty this model returned"), "{layout}");
        assert!(layout.contains("obs[14:28]: obs[0:7] of the 2 previous steps"), "{layout}");
        m.obs.measured_rate = true;
        let layout = m.obs_layout();
        assert!(layout.contains("obs[14:17]: the gyro's body rate"), "{layout}");
        assert!(layout.contains("obs[17:31]: obs[0:7] of the 2 previous steps"), "{layout}");
        m.obs.duty_residual = true;
        let layout = m.obs_layout();
        assert!(layout.contains("obs[17:21]: duty residual per motor"), "{layout}");
        assert!(layout.contains("k = 0.0768") && layout.contains("and 0.0392"), "{layout}");
        assert!(layout.contains("obs[21:35]: obs[0:7] of the 2 previous steps"), "{layout}");
    }
}
