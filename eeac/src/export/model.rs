//! The exported model: a checkpoint's deterministic policy as plain layers,
//! its normaliser and its observation layout, which the ONNX (`onnx`) and
//! C (`c`) writers read.

use anyhow::{Result, bail};
use eeac_common::agent::Agent;
use eeac_common::checkpoint::Checkpoint;
use eeac_common::nn::{Head, SIGMOID_PREACT_LIMIT};
use eeac_common::obs_norm;
use eeac_common::observation::{BASE_OBS_DIM, ObsConfig};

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
    /// The MLP, input first; every layer but the last is followed by tanh.
    pub layers: Vec<Layer>,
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
        if agent.policy.gru().is_some() {
            bail!(
                "the policy is recurrent (ppo.recurrent = \"gru\"): the ONNX and C writers export only the \
                 feed-forward network, so it cannot be exported; evaluate it with eeac eval"
            );
        }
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
        // The same coefficients `PolicyController` multiplies by.
        let mut norm = agent.obs_norm.enabled.then(|| {
            let (mean, inv_std) = agent.obs_norm.coefficients();
            Norm { mean, inv_std, clip: obs_norm::CLIP as f32 }
        });
        // Critic-only inputs (the actuator noise state) are not the policy's:
        // its weights on them are held at zero, so leaving them out computes
        // the same duty, and a flight controller could not supply them.
        let width = config.obs.policy_inputs().end;
        let first = &mut layers[0];
        if width < first.n_in {
            let n_in = first.n_in;
            let dropped = first.weight.chunks(n_in).flat_map(|row| &row[width..]);
            if dropped.clone().any(|w| *w != 0.0) {
                bail!("the policy has non-zero weights on the critic-only inputs: it cannot be exported without them");
            }
            first.weight = first.weight.chunks(n_in).flat_map(|row| row[..width].to_vec()).collect();
            first.n_in = width;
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
            layers,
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
        self.layers[0].n_in
    }

    /// Whether the observation holds more than the paper's 7 values, so
    /// that the caller keeps state between calls.
    pub fn has_state(&self) -> bool {
        self.obs_dim() > BASE_OBS_DIM
    }

    /// The sigmoid head's pre-activation clamp, if the head is the sigmoid.
    pub fn sigmoid_limit(&self) -> Option<f32> {
        (self.head == Head::Sigmoid).then_some(SIGMOID_PREACT_LIMIT as f32)
    }

    /// Parameters of the network (weights and biases).
    pub fn num_params(&self) -> usize {
        self.layers.iter().map(|l| l.weight.len() + l.bias.len()).sum()
    }

    /// Floating-point operations of one call: a multiply and an add per
    /// weight, a subtract and a multiply per normalised input; the
    /// transcendental calls are counted apart: `(flops, tanh calls, exp
    /// calls)`.
    pub fn flops(&self) -> (usize, usize, usize) {
        let mac: usize = self.layers.iter().map(|l| 2 * l.n_in * l.n_out).sum();
        let norm = if self.norm.is_some() { 2 * self.obs_dim() } else { 0 };
        let sigmoid = if self.head == Head::Sigmoid { 2 * 4 } else { 0 };
        let hidden: usize = self.layers[..self.layers.len() - 1].iter().map(|l| l.n_out).sum();
        let exp = if self.head == Head::Sigmoid { 4 } else { 0 };
        (mac + norm + sigmoid, hidden, exp)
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
        format!(
            "eeac rate-controller policy from {} (run {}, step {}, policy version {}, tensors_sha256 {}): \
             raw observation [N, {}] to the deterministic PWM duty [N, 4] in [0, 1]; {}, observation \
             normalisation {}, control period {} s.",
            self.source,
            self.run_id,
            self.step,
            self.policy_version,
            self.tensors_sha256,
            self.obs_dim(),
            head,
            if self.norm.is_some() { "baked in" } else { "off in this run" },
            self.dt_s
        )
    }

    /// Key–value metadata of the source checkpoint and the model.
    pub fn metadata(&self) -> Vec<(&'static str, String)> {
        vec![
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
        ]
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
            layers,
            norm: norm.then(|| Norm { mean: vec![0.1; 7], inv_std: vec![2.0; 7], clip: 10.0 }),
            step: 1234,
            policy_version: 5,
            run_id: "test-run".into(),
            tensors_sha256: "ab".repeat(32),
            source: "step-000001234.safetensors".into(),
        }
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
