//! The PPO agent as a unit: policy and value networks, observation
//! normaliser and optimiser state, and their mapping to checkpoint tensors.
//!
//! Tensor names and shapes in a checkpoint (row-major, little-endian):
//!
//! | name | dtype | shape | meaning |
//! |---|---|---|---|
//! | `policy.fc0.weight` | F32 | \[32, 7\] | first hidden layer, `W[out][in]` |
//! | `policy.fc0.bias` | F32 | \[32\] | |
//! | `policy.fc1.weight` | F32 | \[32, 32\] | second hidden layer |
//! | `policy.fc1.bias` | F32 | \[32\] | |
//! | `policy.fc2.weight` | F32 | \[4, 32\] | output layer (before the head) |
//! | `policy.fc2.bias` | F32 | \[4\] | |
//! | `policy.log_std` | F32 | \[4\] | log standard deviation per motor |
//! | `value.fc0.weight` … `value.fc2.bias` | F32 | as above, output \[1, 32\], \[1\] | value network |
//! | `obs_norm.mean` | F64 | \[7\] | running mean of raw observations |
//! | `obs_norm.var` | F64 | \[7\] | running (population) variance |
//! | `obs_norm.count` | F64 | \[1\] | observations seen |
//! | `obs_norm.m2` | F64 | \[7\] | sum of squared deviations (exact resume) |
//! | `adam.policy.m`, `adam.policy.v` | F32 | \[1448\] | Adam moments, flat policy layout |
//! | `adam.value.m`, `adam.value.v` | F32 | \[1345\] | Adam moments, flat value layout |
//! | `adam.policy.step`, `adam.value.step` | F64 | \[1\] | Adam step counts |
//!
//! A recurrent policy (`ppo.recurrent = "gru"`, `H = ppo.gru_hidden`) has
//! no `policy.fc0`: its GRU takes that place, and its MLP is `policy.fc0`
//! (\[32, H\]) and `policy.fc1` (\[4, 32\]), fed by the GRU's state. The
//! GRU's tensors are PyTorch's `nn.GRU` ones, gates `r`, `z`, `n` from the
//! top: `policy.gru.weight_ih` (\[3H, 7\]), `policy.gru.weight_hh`
//! (\[3H, H\]), `policy.gru.bias_ih` and `policy.gru.bias_hh` (\[3H\]).
//! The Adam moments follow the flat layout of `crate::nn::Policy` (MLP,
//! GRU, `log_std`). The hidden size is the configuration's and the
//! tensors' shapes; a checkpoint whose tensors do not have the shapes its
//! configuration gives is refused, naming the tensor.
//!
//! The deterministic action of a checkpoint for a raw observation `o` is
//! `h = tanh(W0 x + b0)`, `h = tanh(W1 h + b1)`, `z = W2 h + b2`,
//! `a = sigmoid(z)` (or `z` for the linear head), with
//! `x = clip((o − mean) / sqrt(var + 1e-8), −10, 10)` when `ppo.obs_norm` is
//! on in the checkpoint's configuration (metadata `config`), `x = o` otherwise.

use std::collections::BTreeMap;

use crate::checkpoint::{Checkpoint, CheckpointMeta, Tensor};
use crate::config::Config;
use crate::env::ACT_DIM;
use crate::error::{Error, Result};
use crate::eval::Controller;
use crate::nn::{
    Adam, Gru, Head, Mlp, Policy, Value, policy_num_params, recurrent_policy_num_params, value_num_params,
};
use crate::obs_norm::{ObsNormalizer, ObsStats};
use crate::observation::ObsConfig;
use crate::pid::ResidualConfig;
use crate::rollout::PolicySnapshot;
use crate::seed;
use crate::train::Recurrent;

/// Stream index of the network initialisation draws.
pub const INIT_STREAM: u64 = 0x1417;

/// Policy, value net, normaliser and optimisers.
#[derive(Clone, Debug)]
pub struct Agent {
    /// The Gaussian policy.
    pub policy: Policy<f32>,
    /// The value function.
    pub value: Value<f32>,
    /// Observation normaliser.
    pub obs_norm: ObsNormalizer,
    /// Adam state of the policy parameters.
    pub adam_policy: Adam<f32>,
    /// Adam state of the value parameters.
    pub adam_value: Adam<f32>,
}

impl Agent {
    /// A freshly initialised agent for `config`, drawn from the run seed's
    /// initialisation stream.
    pub fn new(config: &Config) -> Agent {
        let mut rng = seed::rng(config.run.seed, &[INIT_STREAM]);
        let obs_dim = config.obs.dim();
        let ppo = &config.ppo;
        let mut policy = match ppo.recurrent {
            Recurrent::None => Policy::new(ppo.head, obs_dim, ppo.log_std_init, &mut rng),
            Recurrent::Gru => Policy::with_gru(ppo.head, obs_dim, ppo.gru_hidden, ppo.log_std_init, &mut rng),
        };
        if let Some(duty) = config.ppo.initial_mean_duty {
            policy.set_initial_mean(duty);
        }
        // Critic-only inputs: the policy never reads them (`crate::observation`).
        policy.blind_inputs(config.obs.critic_inputs());
        let value = Value::new(obs_dim, &mut rng);
        Agent {
            adam_policy: Adam::new(policy.params().len()),
            adam_value: Adam::new(value.params().len()),
            policy,
            value,
            obs_norm: ObsNormalizer::new(config.ppo.obs_norm, obs_dim),
        }
    }

    /// What actors need of version `version`.
    pub fn snapshot(&self, version: u64) -> PolicySnapshot {
        PolicySnapshot { version, policy_params: self.policy.params().to_vec(), obs_norm: self.obs_norm.clone() }
    }

    /// The agent as checkpoint tensors.
    pub fn to_tensors(&self) -> BTreeMap<String, Tensor> {
        let mut t = BTreeMap::new();
        put_mlp(&mut t, "policy", self.policy.mlp(), self.policy.params());
        if let Some(gru) = self.policy.gru() {
            put_gru(&mut t, gru, &self.policy.params()[self.policy.gru_range()]);
        }
        t.insert("policy.log_std".into(), Tensor::f32(&[ACT_DIM], self.policy.log_std().to_vec()));
        put_mlp(&mut t, "value", self.value.mlp(), self.value.params());
        let s = &self.obs_norm.stats;
        let dim = s.dim();
        t.insert("obs_norm.mean".into(), Tensor::f64(&[dim], s.mean.clone()));
        t.insert("obs_norm.var".into(), Tensor::f64(&[dim], s.var()));
        t.insert("obs_norm.count".into(), Tensor::f64(&[1], vec![s.count]));
        t.insert("obs_norm.m2".into(), Tensor::f64(&[dim], s.m2.clone()));
        for (name, adam) in [("policy", &self.adam_policy), ("value", &self.adam_value)] {
            t.insert(format!("adam.{name}.m"), Tensor::f32(&[adam.m.len()], adam.m.clone()));
            t.insert(format!("adam.{name}.v"), Tensor::f32(&[adam.v.len()], adam.v.clone()));
            t.insert(format!("adam.{name}.step"), Tensor::f64(&[1], vec![adam.step as f64]));
        }
        t
    }

    /// A checkpoint of the agent with `meta`.
    pub fn to_checkpoint(&self, meta: CheckpointMeta) -> Checkpoint {
        Checkpoint { meta, tensors: self.to_tensors() }
    }

    /// Rebuilds an agent from a checkpoint, checking every tensor's shape.
    /// Returns the agent and the configuration it was trained with.
    pub fn from_checkpoint(checkpoint: &Checkpoint) -> Result<(Agent, Config)> {
        let config = Config::from_toml_str(&checkpoint.meta.config_toml)
            .map_err(|e| Error::InvalidCheckpoint(format!("its configuration does not load: {e}")))?;
        let shape = |e: crate::nn::ShapeError| Error::InvalidCheckpoint(e.to_string());
        let obs_dim = config.obs.dim();
        let (head, hidden) = (config.ppo.head, config.ppo.gru_hidden);
        let build = |params: Vec<f32>| match config.ppo.recurrent {
            Recurrent::None => Policy::from_params(head, obs_dim, params),
            Recurrent::Gru => Policy::from_params_gru(head, obs_dim, hidden, params),
        };
        let n_policy = match config.ppo.recurrent {
            Recurrent::None => policy_num_params(obs_dim),
            Recurrent::Gru => recurrent_policy_num_params(obs_dim, hidden),
        };
        let n_value = value_num_params(obs_dim);
        let shape_of = build(vec![0.0; n_policy]).map_err(shape)?;
        let mut policy_params = take_mlp(checkpoint, "policy", shape_of.mlp())?;
        match shape_of.gru() {
            Some(gru) => policy_params.extend(take_gru(checkpoint, gru)?),
            None => {
                if let Some(name) = checkpoint.tensors.keys().find(|k| k.starts_with("policy.gru.")) {
                    return Err(Error::InvalidCheckpoint(format!(
                        "it holds {name} of a recurrent policy, but its configuration has ppo.recurrent = \"none\""
                    )));
                }
            }
        }
        policy_params.extend_from_slice(checkpoint.f32("policy.log_std", &[ACT_DIM])?);
        let policy = build(policy_params).map_err(shape)?;
        let value_mlp = Value::<f32>::from_params(obs_dim, vec![0.0; n_value]).map_err(shape)?;
        let value = Value::from_params(obs_dim, take_mlp(checkpoint, "value", value_mlp.mlp())?).map_err(shape)?;
        let mean = checkpoint.f64("obs_norm.mean", &[obs_dim])?.to_vec();
        let m2 = checkpoint.f64("obs_norm.m2", &[obs_dim])?.to_vec();
        let count = checkpoint.f64("obs_norm.count", &[1])?[0];
        let obs_norm = ObsNormalizer { enabled: config.ppo.obs_norm, stats: ObsStats { count, mean, m2 } };
        let adam = |name: &str, len: usize| -> Result<Adam<f32>> {
            let m = checkpoint.f32(&format!("adam.{name}.m"), &[len])?.to_vec();
            let v = checkpoint.f32(&format!("adam.{name}.v"), &[len])?.to_vec();
            let step = checkpoint.f64(&format!("adam.{name}.step"), &[1])?[0];
            if !step.is_finite() || step < 0.0 || step.fract() != 0.0 {
                return Err(Error::InvalidCheckpoint(format!("adam.{name}.step {step} is not a step count")));
            }
            Adam::from_state(m, v, step as u64).map_err(shape)
        };
        if !count.is_finite() || count < 0.0 || count.fract() != 0.0 {
            return Err(Error::InvalidCheckpoint(format!(
                "obs_norm.count {count} is not a whole number of observations"
            )));
        }
        let agent = Agent {
            adam_policy: adam("policy", n_policy)?,
            adam_value: adam("value", n_value)?,
            policy,
            value,
            obs_norm,
        };
        let all_finite = agent.policy.params().iter().chain(agent.value.params()).all(|v| v.is_finite())
            && agent.obs_norm.stats.mean.iter().chain(&agent.obs_norm.stats.m2).all(|v| v.is_finite());
        if !all_finite {
            return Err(Error::InvalidCheckpoint("a weight or normaliser statistic is not finite".into()));
        }
        Ok((agent, config))
    }
}

fn put_mlp(t: &mut BTreeMap<String, Tensor>, prefix: &str, mlp: &Mlp, params: &[f32]) {
    let sizes = mlp.sizes();
    for layer in 0..mlp.num_layers() {
        let (w, b) = mlp.layer_ranges(layer);
        let (n_in, n_out) = (sizes[layer], sizes[layer + 1]);
        t.insert(format!("{prefix}.fc{layer}.weight"), Tensor::f32(&[n_out, n_in], params[w].to_vec()));
        t.insert(format!("{prefix}.fc{layer}.bias"), Tensor::f32(&[n_out], params[b].to_vec()));
    }
}

/// The names of a GRU's tensors in a checkpoint, with their ranges in its
/// flat parameters and their shapes.
fn gru_tensors(gru: &Gru) -> [(&'static str, std::ops::Range<usize>, Vec<usize>); 4] {
    let r = gru.ranges();
    let (g3, n_in, h) = (3 * gru.hidden_dim(), gru.input_dim(), gru.hidden_dim());
    [
        ("policy.gru.weight_ih", r.w_ih, vec![g3, n_in]),
        ("policy.gru.weight_hh", r.w_hh, vec![g3, h]),
        ("policy.gru.bias_ih", r.b_ih, vec![g3]),
        ("policy.gru.bias_hh", r.b_hh, vec![g3]),
    ]
}

fn put_gru(t: &mut BTreeMap<String, Tensor>, gru: &Gru, params: &[f32]) {
    for (name, range, shape) in gru_tensors(gru) {
        t.insert(name.into(), Tensor::f32(&shape, params[range].to_vec()));
    }
}

fn take_gru(c: &Checkpoint, gru: &Gru) -> Result<Vec<f32>> {
    let mut params = vec![0.0; gru.num_params()];
    for (name, range, shape) in gru_tensors(gru) {
        params[range].copy_from_slice(c.f32(name, &shape)?);
    }
    Ok(params)
}

fn take_mlp(c: &Checkpoint, prefix: &str, mlp: &Mlp) -> Result<Vec<f32>> {
    let sizes = mlp.sizes();
    let mut params = vec![0.0; mlp.num_params()];
    for layer in 0..mlp.num_layers() {
        let (w, b) = mlp.layer_ranges(layer);
        let (n_in, n_out) = (sizes[layer], sizes[layer + 1]);
        params[w].copy_from_slice(c.f32(&format!("{prefix}.fc{layer}.weight"), &[n_out, n_in])?);
        params[b].copy_from_slice(c.f32(&format!("{prefix}.fc{layer}.bias"), &[n_out])?);
    }
    Ok(params)
}

/// A trained policy as a controller: normalise, then the mean action.
#[derive(Clone, Debug)]
pub struct PolicyController {
    /// The policy.
    policy: Policy<f32>,
    /// Normaliser coefficients `(mean, 1/std)`, or `None` when off.
    norm: Option<(Vec<f32>, Vec<f32>)>,
    /// The observation layout the policy was trained with, when known.
    obs: Option<ObsConfig>,
    /// A recurrent policy's state (zeros at the start of an episode);
    /// empty for a feed-forward policy.
    state: Vec<f32>,
    /// The PID the policy's actions are added to, as it was trained
    /// (`[residual]`), when known.
    residual: Option<ResidualConfig>,
}

impl PolicyController {
    /// The deterministic controller of `agent`.
    pub fn new(agent: &Agent) -> PolicyController {
        PolicyController {
            policy: agent.policy.clone(),
            norm: agent.obs_norm.enabled.then(|| agent.obs_norm.coefficients()),
            obs: None,
            state: vec![0.0; agent.policy.state_dim()],
            residual: None,
        }
    }

    /// The controller of a checkpoint with the configuration it was trained
    /// with: it then observes that run's `[obs]` layout, and adds its
    /// actions to that run's `[residual]` PID, wherever it is evaluated.
    pub fn trained_with(agent: &Agent, config: &Config) -> PolicyController {
        PolicyController {
            obs: Some(config.obs.clone()),
            residual: Some(config.residual.clone()),
            ..PolicyController::new(agent)
        }
    }

    /// Deterministic actions for a batch of raw observations of a
    /// feed-forward policy (for a recurrent one, a batch of one, the next
    /// step of its episode).
    pub fn act_batch(&mut self, obs: &[f32], actions: &mut [f32]) {
        let x = match &self.norm {
            None => std::borrow::Cow::Borrowed(obs),
            Some((mean, inv_std)) => {
                let mut x = vec![0.0; obs.len()];
                crate::obs_norm::apply_with(mean, inv_std, obs, &mut x);
                std::borrow::Cow::Owned(x)
            }
        };
        if self.state.is_empty() {
            self.policy.act_deterministic(&x, actions);
        } else {
            self.policy.act_deterministic_step(&x, &mut self.state, actions);
        }
    }

    /// A recurrent policy's state after the last step (empty for a
    /// feed-forward policy).
    pub fn state(&self) -> &[f32] {
        &self.state
    }

    /// The head of the policy.
    pub fn head(&self) -> Head {
        self.policy.head()
    }
}

impl Controller for PolicyController {
    /// A new episode: a recurrent policy's state starts at zero, as the
    /// actors start it.
    fn reset(&mut self) {
        self.state.fill(0.0);
    }

    fn act(&mut self, obs: &[f32], _target_rad_s: [f64; 3]) -> [f32; ACT_DIM] {
        let mut out = [0.0; ACT_DIM];
        self.act_batch(obs, &mut out);
        out
    }

    fn observation(&self) -> Option<&ObsConfig> {
        self.obs.as_ref()
    }

    fn obs_dim(&self) -> Option<usize> {
        Some(self.policy.obs_dim())
    }

    fn residual(&self) -> Option<ResidualConfig> {
        self.residual.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::CheckpointMeta;

    fn meta(config: &Config) -> CheckpointMeta {
        CheckpointMeta {
            step: 5,
            policy_version: 2,
            updates: 2,
            run_id: "t".into(),
            config_toml: config.to_toml_string(),
        }
    }

    #[test]
    fn checkpoint_round_trip_gives_identical_outputs() {
        let extended = Config {
            obs: crate::observation::ObsConfig {
                error_integral: true,
                previous_action: true,
                history: 1,
                ..Default::default()
            },
            ..Default::default()
        };
        for config in [Config::default(), extended] {
            round_trip(&config);
        }
    }

    fn round_trip(config: &Config) {
        let config = config.clone();
        let dim = config.obs.dim();
        let mut agent = Agent::new(&config);
        assert_eq!(agent.policy.obs_dim(), dim);
        for i in 0..50 {
            let o: Vec<f32> = (0..dim).map(|k| (i * 7 + k) as f32 * 0.1 - 2.0).collect();
            agent.obs_norm.stats.push(&o);
        }
        agent.adam_policy.step = 17;
        agent.adam_policy.m[3] = 0.25;
        let bytes = agent.to_checkpoint(meta(&config)).to_bytes().expect("serialises");
        let (back, back_config) =
            Agent::from_checkpoint(&Checkpoint::from_bytes(&bytes).expect("verifies")).expect("loads");
        assert_eq!(back_config, config);
        assert_eq!(back.policy.params(), agent.policy.params());
        assert_eq!(back.value.params(), agent.value.params());
        assert_eq!(back.obs_norm, agent.obs_norm);
        assert_eq!(back.adam_policy, agent.adam_policy);
        assert_eq!(back.adam_value, agent.adam_value);
        // A recurrent controller acts for one environment at a time.
        let batch = if agent.policy.gru().is_some() { 1 } else { 5 };
        let obs: Vec<f32> = (0..batch * dim).map(|k| (k as f32 * 0.37).sin() * 3.0).collect();
        let (mut a, mut b) = (vec![0.0; batch * ACT_DIM], vec![0.0; batch * ACT_DIM]);
        PolicyController::new(&agent).act_batch(&obs, &mut a);
        PolicyController::new(&back).act_batch(&obs, &mut b);
        assert_eq!(a, b);
        assert!(a.iter().all(|v| *v > 0.0 && *v < 1.0), "sigmoid head: {a:?}");
    }

    #[test]
    fn wrong_shapes_are_refused() {
        let config = Config::default();
        let mut c = Agent::new(&config).to_checkpoint(meta(&config));
        c.tensors.insert("policy.fc1.weight".into(), Tensor::f32(&[32, 31], vec![0.0; 32 * 31]));
        let err = Agent::from_checkpoint(&c).expect_err("shape mismatch refused").to_string();
        assert!(err.contains("policy.fc1.weight"), "{err}");
        let mut c = Agent::new(&config).to_checkpoint(meta(&config));
        c.tensors.remove("obs_norm.m2");
        assert!(Agent::from_checkpoint(&c).expect_err("missing tensor refused").to_string().contains("obs_norm.m2"));
        let mut c = Agent::new(&config).to_checkpoint(meta(&config));
        c.tensors.insert("policy.log_std".into(), Tensor::f32(&[ACT_DIM], vec![f32::NAN; ACT_DIM]));
        assert!(Agent::from_checkpoint(&c).expect_err("NaN refused").to_string().contains("not finite"));
    }

    /// The default configuration with a recurrent policy of 12 units, on
    /// minibatches of two 25-step segments.
    fn recurrent() -> Config {
        let mut c = Config::default();
        c.ppo.recurrent = Recurrent::Gru;
        c.ppo.gru_hidden = 12;
        c.ppo.minibatch_size = 50;
        c
    }

    #[test]
    fn a_recurrent_checkpoint_round_trips_and_a_mismatched_one_is_refused() {
        let config = recurrent();
        round_trip(&config);
        let c = Agent::new(&config).to_checkpoint(meta(&config));
        assert_eq!(c.tensors["policy.gru.weight_ih"].shape, vec![36, 7]);
        assert_eq!(c.tensors["policy.gru.weight_hh"].shape, vec![36, 12]);
        assert_eq!(c.tensors["policy.fc0.weight"].shape, vec![32, 12]);
        assert!(!c.tensors.contains_key("policy.fc2.weight"));
        // A GRU of another width than the configuration's.
        let mut wrong = c.clone();
        wrong.tensors.insert("policy.gru.weight_hh".into(), Tensor::f32(&[30, 10], vec![0.0; 300]));
        let err = Agent::from_checkpoint(&wrong).expect_err("shape mismatch refused").to_string();
        assert!(err.contains("policy.gru.weight_hh"), "{err}");
        // The configuration says 16 units, the tensors have 12.
        let mut wider = recurrent();
        wider.ppo.gru_hidden = 16;
        let relabelled = Checkpoint { meta: meta(&wider), tensors: c.tensors.clone() };
        assert!(Agent::from_checkpoint(&relabelled).is_err());
        // GRU tensors under a feed-forward configuration.
        let plain = Checkpoint { meta: meta(&Config::default()), tensors: c.tensors.clone() };
        let err = Agent::from_checkpoint(&plain).expect_err("recurrent tensors, feed-forward config").to_string();
        assert!(err.contains("policy.gru") || err.contains("policy.fc"), "{err}");
    }

    #[test]
    fn a_recurrent_controller_keeps_its_state_within_an_episode_and_resets_it() {
        let agent = Agent::new(&recurrent());
        let mut controller = PolicyController::new(&agent);
        let obs: Vec<[f32; 7]> = (0..6).map(|t| std::array::from_fn(|k| ((t * 7 + k) as f32 * 0.61).sin())).collect();
        let episode = |c: &mut PolicyController| -> Vec<[f32; ACT_DIM]> {
            c.reset();
            obs.iter().map(|o| c.act(o, [0.0; 3])).collect()
        };
        let first = episode(&mut controller);
        assert!(controller.state().iter().any(|v| *v != 0.0));
        // A reset starts the next episode from zero: the same actions.
        assert_eq!(episode(&mut controller), first);
        // The state matters: the same observation later in the episode
        // gives another action than at its start.
        controller.reset();
        let at_start = controller.act(&obs[3], [0.0; 3]);
        assert_ne!(at_start, first[3]);
        // The policy stepped by hand from a zero state gives the same.
        let mut policy = agent.policy.clone();
        let mut state = vec![0.0; 12];
        let norm: Vec<f32> = {
            let (mean, inv_std) = agent.obs_norm.coefficients();
            let mut x = vec![0.0; 7];
            crate::obs_norm::apply_with(&mean, &inv_std, &obs[0], &mut x);
            x
        };
        let mut a = [0.0; ACT_DIM];
        policy.act_deterministic_step(&norm, &mut state, &mut a);
        assert_eq!(a, first[0]);
    }

    #[test]
    fn same_seed_same_init_different_seed_different() {
        let mut config = Config::default();
        let a = Agent::new(&config);
        let b = Agent::new(&config);
        assert_eq!(a.policy.params(), b.policy.params());
        config.run.seed += 1;
        assert_ne!(Agent::new(&config).policy.params(), a.policy.params());
    }
}
