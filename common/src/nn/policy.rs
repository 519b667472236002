//! The Gaussian policy: an MLP that gives the mean of each motor's action,
//! and a learned, state-independent log standard deviation per motor.

use std::f64::consts::SQRT_2;
use std::ops::Range;

use serde::{Deserialize, Serialize};

use super::gru::{Gru, GruCache};
use super::kernel::Kernel;
use super::mlp::{Mlp, MlpCache};
use super::real::Real;
use super::{ShapeError, check_len};
use crate::env::ACT_DIM;
use crate::observation::{BASE_OBS_DIM, MAX_OBS_DIM};
use crate::seed::Rng;

/// Width of both hidden layers of the policy and value nets (the paper's
/// section V-A: two hidden layers of 32 units).
pub const HIDDEN: usize = 32;

/// Layer widths of the policy MLP for `obs_dim` inputs: 7 → 32 → 32 → 4
/// with the paper's observation.
fn policy_sizes(obs_dim: usize) -> [usize; 4] {
    [obs_dim, HIDDEN, HIDDEN, ACT_DIM]
}

/// Parameters of the policy MLP alone: 256 + 1056 + 132 with the paper's
/// 7 inputs.
const fn policy_mlp_num_params(obs_dim: usize) -> usize {
    (obs_dim + 1) * HIDDEN + (HIDDEN + 1) * HIDDEN + (HIDDEN + 1) * ACT_DIM
}

/// Length of the policy's flat parameters for `obs_dim` inputs: the MLP's,
/// then `log_std`'s 4 (1444 + 4 with the paper's observation).
pub const fn policy_num_params(obs_dim: usize) -> usize {
    policy_mlp_num_params(obs_dim) + ACT_DIM
}

/// The observation width of a policy with `num_params` flat parameters, if
/// there is one between 1 and [`MAX_OBS_DIM`].
pub fn obs_dim_of_policy(num_params: usize) -> Option<usize> {
    let fixed = policy_num_params(0);
    let extra = num_params.checked_sub(fixed)?;
    let dim = extra / HIDDEN;
    (extra % HIDDEN == 0 && (1..=MAX_OBS_DIM).contains(&dim)).then_some(dim)
}

/// Layer widths of the MLP above a GRU of `hidden` units: the GRU takes
/// the place of the first tanh layer, so `hidden` → 32 → 4.
fn recurrent_policy_sizes(hidden: usize) -> [usize; 3] {
    [hidden, HIDDEN, ACT_DIM]
}

/// Length of the flat parameters of a recurrent policy for `obs_dim`
/// inputs and a GRU of `hidden` units: the MLP `hidden` → 32 → 4, then the
/// GRU's `3·hidden·(obs_dim + hidden + 2)`, then `log_std`'s 4.
pub const fn recurrent_policy_num_params(obs_dim: usize, hidden: usize) -> usize {
    (hidden + 1) * HIDDEN + (HIDDEN + 1) * ACT_DIM + 3 * hidden * (obs_dim + hidden + 2) + ACT_DIM
}

/// Zeroes the input weights `W[j][i]`, `i ∈ inputs`, of the input layer
/// whose `rows × obs_dim` weight matrix starts at `start` in a flat policy
/// vector (parameters or their gradient).
fn zero_input_columns<T: Real>(values: &mut [T], start: usize, rows: usize, obs_dim: usize, inputs: Range<usize>) {
    for j in 0..rows {
        values[start + j * obs_dim + inputs.start..start + j * obs_dim + inputs.end].fill(T::ZERO);
    }
}

/// Length of the policy's flat parameters with the paper's 7 inputs: 1448.
pub const POLICY_NUM_PARAMS: usize = policy_num_params(BASE_OBS_DIM);

/// The widest GRU a recurrent policy may have (`ppo.gru_hidden`): wide
/// enough for a rate controller, small enough that the fixed-size
/// parameter message of the shared-memory plane stays under 100 kB.
pub const MAX_GRU_HIDDEN: usize = 64;

/// Longest flat policy any configuration can have (the largest
/// observation of [`crate::observation`], with the widest GRU).
pub const MAX_POLICY_NUM_PARAMS: usize = {
    let (mlp, gru) = (policy_num_params(MAX_OBS_DIM), recurrent_policy_num_params(MAX_OBS_DIM, MAX_GRU_HIDDEN));
    if mlp > gru { mlp } else { gru }
};

/// Orthogonal-init gains of the policy's layers: √2 for the tanh layers and
/// 0.01 for the output, so the initial mean barely depends on the
/// observation (OpenAI baselines' `ppo2` and CleanRL's
/// `ppo_continuous_action.py`, `layer_init(..., std=0.01)`).
pub const POLICY_INIT_GAINS: [f64; 3] = [SQRT_2, SQRT_2, 0.01];

/// The sigmoid head clamps its pre-activation to `±SIGMOID_PREACT_LIMIT`.
///
/// `sigmoid(15) = 1 − 3.1e-7` is still below 1 in `f32`, whereas `sigmoid(17)`
/// already rounds to exactly 1; the clamp keeps the mean strictly inside
/// (0, 1) for any input. Beyond it the true slope is below 3.1e-7, so the
/// zero gradient of the clamp loses nothing that matters.
pub const SIGMOID_PREACT_LIMIT: f64 = 15.0;

/// `½ ln(2π)`, the normalising constant of a unit Gaussian's log-density.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// How the policy MLP's output `z` becomes the action mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Head {
    /// The paper's change (section V-A): `mean = sigmoid(z)`, inside (0, 1),
    /// the PWM range the ESCs take.
    Sigmoid,
    /// The GymFC-default PPO baseline: `mean = z`; the environment clips the
    /// action to [0, 1].
    Linear,
}

impl Head {
    /// The mean for the MLP output `z`, and `d mean / d z`.
    #[inline]
    pub fn mean_and_slope<T: Real>(self, z: T) -> (T, T) {
        match self {
            Head::Linear => (z, T::ONE),
            Head::Sigmoid => {
                let limit = T::from_f64(SIGMOID_PREACT_LIMIT);
                if z > limit || z < -limit {
                    let m = T::ONE / (T::ONE + (-clamp(z, -limit, limit)).exp());
                    (m, T::ZERO)
                } else {
                    let m = T::ONE / (T::ONE + (-z).exp());
                    (m, m * (T::ONE - m))
                }
            }
        }
    }
}

/// `x` clamped to `[lo, hi]` (NaN stays NaN).
#[inline]
pub(super) fn clamp<T: Real>(x: T, lo: T, hi: T) -> T {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

/// Log-density of `action` under the diagonal Gaussian with `mean` and
/// per-dimension `log_std`, summed over the dimensions:
/// `Σ_d −(a_d − μ_d)² / (2σ_d²) − ln σ_d − ½ ln 2π` (as
/// `torch.distributions.Normal.log_prob(...).sum(1)`).
pub fn gaussian_log_prob<T: Real>(action: &[T], mean: &[T], log_std: &[T]) -> T {
    debug_assert_eq!(action.len(), mean.len());
    debug_assert_eq!(action.len(), log_std.len());
    let half_ln_2pi = T::from_f64(HALF_LN_2PI);
    let half = T::from_f64(0.5);
    let mut total = T::ZERO;
    for ((&a, &m), &s) in action.iter().zip(mean).zip(log_std) {
        let diff = a - m;
        total += -half * diff * diff * (-(s + s)).exp() - s - half_ln_2pi;
    }
    total
}

/// Differential entropy of the diagonal Gaussian with per-dimension
/// `log_std`: `Σ_d ½ + ½ ln 2π + ln σ_d` (as
/// `torch.distributions.Normal.entropy().sum(1)`). It does not depend on the
/// mean.
pub fn gaussian_entropy<T: Real>(log_std: &[T]) -> T {
    let per_dim = T::from_f64(0.5 + HALF_LN_2PI);
    log_std.iter().fold(T::ZERO, |total, &s| total + per_dim + s)
}

/// The policy: `a ~ N(mean(obs), diag(exp(log_std))²)` with
/// `mean = head(MLP(obs))` and the MLP 7 → 32 → 32 → 4.
///
/// Parameters are one flat vector of [`POLICY_NUM_PARAMS`] values: the MLP's
/// (layout at [`Mlp::layer_ranges`]) followed by `log_std`
/// ([`Policy::log_std_range`]), so Adam, the gradient clip and checkpoints
/// treat `log_std` like any other parameter. Methods that run the network
/// take `&mut self` because they reuse the activation buffers inside.
///
/// A **recurrent** policy ([`Policy::with_gru`]) has a [`Gru`] of `H`
/// units as its input layer in place of the first tanh layer:
/// `h_t = GRU(obs_t, h_{t−1})`, `mean = head(MLP(h_t))` with the MLP
/// `H` → 32 → 4. Its flat parameters are the MLP's, then the GRU's
/// ([`Policy::gru_range`], layout at [`Gru::ranges`]), then `log_std`
/// ([`recurrent_policy_num_params`] in all). It acts one step at a time
/// with a state per environment ([`Policy::sample_step`],
/// [`Policy::act_deterministic_step`]) and is trained on sequences
/// ([`super::Sequences`]).
#[derive(Clone, Debug)]
pub struct Policy<T: Real = f32> {
    /// How the MLP output becomes the mean.
    pub(super) head: Head,
    /// The MLP's shape.
    pub(super) mlp: Mlp,
    /// MLP parameters, then `log_std`.
    pub(super) params: Vec<T>,
    /// Activations of the last forward pass, for the loss's backward pass.
    pub(super) cache: MlpCache<T>,
    /// The recurrent input layer, if the policy has one.
    pub(super) gru: Option<Gru>,
    /// The GRU's activations of the last forward pass.
    pub(super) gru_cache: GruCache<T>,
    /// Scratch: dL/d(GRU output) in the backward pass, and one step's
    /// states in [`Policy::sample_step`].
    pub(super) gru_scratch: Vec<T>,
}

impl<T: Real> Policy<T> {
    /// A freshly initialised policy: orthogonal weights with
    /// [`POLICY_INIT_GAINS`] and zero biases drawn from `rng`, and every
    /// `log_std` set to `log_std_init`.
    ///
    /// `log_std_init` is the learner's choice (docs/reference/ppo.md §1 asks for a std
    /// that is a modest fraction of the [0, 1] action range, not baselines'
    /// std of 1); for example −1.6 gives σ ≈ 0.2.
    pub fn new(head: Head, obs_dim: usize, log_std_init: f64, rng: &mut Rng) -> Self {
        let mlp = Mlp::new(&policy_sizes(obs_dim));
        let mut params = mlp.init_orthogonal(&POLICY_INIT_GAINS, rng);
        params.resize(policy_num_params(obs_dim), T::from_f64(log_std_init));
        Policy::assemble(head, mlp, None, params)
    }

    /// A freshly initialised recurrent policy with a GRU of `hidden` units
    /// as its input layer: the MLP `hidden` → 32 → 4 drawn first, with the
    /// gains of [`POLICY_INIT_GAINS`] past its first (√2 for the tanh
    /// layer, 0.01 for the output), then the GRU ([`Gru::init_orthogonal`]),
    /// and every `log_std` set to `log_std_init`.
    pub fn with_gru(head: Head, obs_dim: usize, hidden: usize, log_std_init: f64, rng: &mut Rng) -> Self {
        let mlp = Mlp::new(&recurrent_policy_sizes(hidden));
        let gru = Gru::new(obs_dim, hidden);
        let mut params = mlp.init_orthogonal(&POLICY_INIT_GAINS[1..], rng);
        params.extend(gru.init_orthogonal::<T>(rng));
        params.resize(recurrent_policy_num_params(obs_dim, hidden), T::from_f64(log_std_init));
        Policy::assemble(head, mlp, Some(gru), params)
    }

    /// A recurrent policy for `obs_dim` inputs and a GRU of `hidden` units
    /// with the given flat parameters, which must be
    /// [`recurrent_policy_num_params`]`(obs_dim, hidden)` long.
    pub fn from_params_gru(head: Head, obs_dim: usize, hidden: usize, params: Vec<T>) -> Result<Self, ShapeError> {
        check_len("recurrent policy parameters", recurrent_policy_num_params(obs_dim, hidden), params.len())?;
        Ok(Policy::assemble(head, Mlp::new(&recurrent_policy_sizes(hidden)), Some(Gru::new(obs_dim, hidden)), params))
    }

    /// A policy of these parts with empty buffers.
    fn assemble(head: Head, mlp: Mlp, gru: Option<Gru>, params: Vec<T>) -> Self {
        Policy { head, mlp, params, cache: MlpCache::new(), gru, gru_cache: GruCache::new(), gru_scratch: Vec::new() }
    }

    /// A policy for `obs_dim` inputs with the given flat parameters (for
    /// example from a checkpoint or from the learner), which must be
    /// [`policy_num_params`]`(obs_dim)` long.
    pub fn from_params(head: Head, obs_dim: usize, params: Vec<T>) -> Result<Self, ShapeError> {
        check_len("policy parameters", policy_num_params(obs_dim), params.len())?;
        Ok(Policy::assemble(head, Mlp::new(&policy_sizes(obs_dim)), None, params))
    }

    /// Observation values the policy takes.
    pub fn obs_dim(&self) -> usize {
        self.gru.map_or_else(|| self.mlp.input_dim(), |g| g.input_dim())
    }

    /// The recurrent input layer, if the policy has one.
    pub fn gru(&self) -> Option<&Gru> {
        self.gru.as_ref()
    }

    /// Values of the state the policy keeps per environment between steps:
    /// the GRU's units, 0 for a feed-forward policy.
    pub fn state_dim(&self) -> usize {
        self.gru.map_or(0, |g| g.hidden_dim())
    }

    /// Where the GRU's parameters live in the flat parameters (and
    /// gradients): right after the MLP's; empty for a feed-forward policy.
    pub fn gru_range(&self) -> Range<usize> {
        let start = self.mlp.num_params();
        start..start + self.gru.map_or(0, |g| g.num_params())
    }

    /// The input layer's weight matrix: where it starts in the flat
    /// parameters and its rows (the GRU's `W_ih`, or the MLP's first layer).
    fn input_weights(&self) -> (usize, usize) {
        match self.gru {
            Some(g) => (self.gru_range().start + g.ranges().w_ih.start, 3 * g.hidden_dim()),
            None => (0, HIDDEN),
        }
    }

    /// Sets the output layer's bias so that a zero MLP output gives the
    /// mean `duty` through the head (the logit for the sigmoid head, `duty`
    /// itself for the linear one). `duty` must lie inside (0, 1) for the
    /// sigmoid head.
    pub fn set_initial_mean(&mut self, duty: f64) {
        let z = match self.head {
            Head::Sigmoid => (duty / (1.0 - duty)).ln(),
            Head::Linear => duty,
        };
        let (_, bias) = self.mlp.layer_ranges(self.mlp.num_layers() - 1);
        self.params[bias].fill(T::from_f64(z));
    }

    /// Makes the policy blind to the inputs `inputs`: zeroes their weights
    /// in the first layer, so the output no longer depends on their values.
    /// [`Policy::mask_input_grads`] keeps them at zero through training.
    pub fn blind_inputs(&mut self, inputs: Range<usize>) {
        let ((start, rows), dim) = (self.input_weights(), self.obs_dim());
        zero_input_columns(&mut self.params, start, rows, dim, inputs);
    }

    /// Zeroes the gradient of the first-layer weights of `inputs` in `grad`
    /// (laid out as [`Policy::params`]), the companion of
    /// [`Policy::blind_inputs`].
    pub fn mask_input_grads(&self, grad: &mut [T], inputs: Range<usize>) {
        let (start, rows) = self.input_weights();
        zero_input_columns(grad, start, rows, self.obs_dim(), inputs);
    }

    /// Whether every first-layer weight of `inputs` is exactly zero.
    pub fn is_blind_to(&self, inputs: Range<usize>) -> bool {
        let ((start, rows), dim) = (self.input_weights(), self.obs_dim());
        (0..rows).all(|j| inputs.clone().all(|i| self.params[start + j * dim + i] == T::ZERO))
    }

    /// The head.
    pub fn head(&self) -> Head {
        self.head
    }

    /// The MLP's shape, whose [`Mlp::layer_ranges`] index into
    /// [`Policy::params`].
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// The flat parameters: MLP, then `log_std`.
    pub fn params(&self) -> &[T] {
        &self.params
    }

    /// The kernel path the policy's passes run on ([`Kernel::active`]
    /// unless changed).
    pub fn kernel(&self) -> Kernel {
        self.cache.kernel()
    }

    /// Runs later passes on `kernel`.
    pub fn set_kernel(&mut self, kernel: Kernel) {
        self.cache.set_kernel(kernel);
        self.gru_cache.set_kernel(kernel);
    }

    /// The flat parameters, for the optimiser.
    pub fn params_mut(&mut self) -> &mut [T] {
        &mut self.params
    }

    /// Replaces the flat parameters (for example with a new policy version
    /// received by an actor), which must be as long as the current ones.
    pub fn set_params(&mut self, params: &[T]) -> Result<(), ShapeError> {
        check_len("policy parameters", self.params.len(), params.len())?;
        self.params.copy_from_slice(params);
        Ok(())
    }

    /// Where `log_std` lives in the flat parameters (and gradients): the
    /// last [`ACT_DIM`] values (`1444..1448` with the paper's observation).
    pub fn log_std_range(&self) -> Range<usize> {
        self.params.len() - ACT_DIM..self.params.len()
    }

    /// The learned log standard deviation, one per motor.
    pub fn log_std(&self) -> &[T] {
        &self.params[self.log_std_range()]
    }

    /// Sets every motor's `log_std` to `value` (a scheduled exploration std).
    pub fn set_log_std(&mut self, value: T) {
        let range = self.log_std_range();
        self.params[range].fill(value);
    }

    /// Runs the MLP on `obs` (`B × obs_dim`) and returns its output `z`
    /// (`B × ACT_DIM`, before the head), keeping the activations.
    ///
    /// # Panics
    /// If the policy is recurrent: it runs on sequences
    /// ([`Policy::forward_z_seq`]) or steps ([`Policy::sample_step`]).
    pub(super) fn forward_z(&mut self, obs: &[T]) -> &[T] {
        assert!(self.gru.is_none(), "a recurrent policy runs on sequences with their states");
        let dim = self.obs_dim();
        assert_eq!(obs.len() % dim, 0, "observation length {} is not a multiple of {dim}", obs.len());
        let mlp_params = self.params.len() - ACT_DIM;
        self.mlp.forward(&self.params[..mlp_params], obs, &mut self.cache)
    }

    /// Runs a recurrent policy on `S` sequences (`obs`: `[t][s][obs_dim]`,
    /// starting from the states `h0`, `[s][H]`, with `resets[t][s]`
    /// zeroing a state before step `t`) and returns the MLP output `z`
    /// (`[t][s][ACT_DIM]`), keeping the activations of both layers.
    ///
    /// # Panics
    /// If the policy is not recurrent, or the lengths do not describe whole
    /// steps of the sequences.
    pub(super) fn forward_z_seq(&mut self, obs: &[T], h0: &[T], resets: &[bool]) -> &[T] {
        let gru = self.gru.expect("forward_z_seq needs a recurrent policy");
        let mlp_len = self.mlp.num_params();
        let hidden = gru.forward(&self.params[self.gru_range()], obs, h0, resets, &mut self.gru_cache);
        self.mlp.forward(&self.params[..mlp_len], hidden, &mut self.cache)
    }

    /// Back-propagates dL/dz (`d_z`, the shape of the last forward pass's
    /// output) through the MLP and, for a recurrent policy, the GRU of the
    /// last [`Policy::forward_z_seq`] (through time, up to each sequence's
    /// initial state), and **adds** the gradient into `grad` (laid out as
    /// [`Policy::params`]; its `log_std` part is left alone).
    pub(super) fn backward_z(&mut self, d_z: &[T], grad: &mut [T]) {
        let mlp_len = self.mlp.num_params();
        let (grad_mlp, grad_rest) = grad.split_at_mut(mlp_len);
        match self.gru {
            None => self.mlp.backward(&self.params[..mlp_len], &mut self.cache, d_z, grad_mlp),
            Some(gru) => {
                let mut d_hidden = std::mem::take(&mut self.gru_scratch);
                d_hidden.resize(self.cache.batch() * gru.hidden_dim(), T::ZERO);
                self.mlp.backward_to_input(&self.params[..mlp_len], &mut self.cache, d_z, grad_mlp, &mut d_hidden);
                let gru_params = &self.params[self.gru_range()];
                gru.backward(gru_params, &mut self.gru_cache, &d_hidden, &mut grad_rest[..gru.num_params()]);
                self.gru_scratch = d_hidden;
            }
        }
    }

    /// One step of every environment for any policy: the MLP output `z`
    /// for `obs` (`B × obs_dim`), and for a recurrent policy the step from
    /// the states `state` (`B × H`, updated in place to the states after
    /// the step). A feed-forward policy takes an empty `state`.
    fn forward_z_step(&mut self, obs: &[T], state: &mut [T]) -> &[T] {
        match self.gru {
            None => {
                assert!(state.is_empty(), "a feed-forward policy keeps no state");
                self.forward_z(obs)
            }
            Some(gru) => {
                let h = gru.hidden_dim();
                assert_eq!(state.len() * self.obs_dim(), obs.len() * h, "state length for the batch");
                let resets = vec![false; state.len() / h];
                let mlp_len = self.mlp.num_params();
                let out = gru.forward(&self.params[self.gru_range()], obs, state, &resets, &mut self.gru_cache);
                state.copy_from_slice(out);
                self.mlp.forward(&self.params[..mlp_len], state, &mut self.cache)
            }
        }
    }

    /// The deterministic action (the mean) of one step of `B` environments
    /// (`obs`: `B × obs_dim`, `actions`: `B × ACT_DIM`). A recurrent policy
    /// steps each environment's state in `state` (`B × H`; zeros start an
    /// episode); a feed-forward one takes an empty `state` and is
    /// [`Policy::act_deterministic`].
    ///
    /// # Panics
    /// If the lengths do not describe the same batch.
    pub fn act_deterministic_step(&mut self, obs: &[T], state: &mut [T], actions: &mut [T]) {
        let head = self.head;
        let z = self.forward_z_step(obs, state);
        assert_eq!(actions.len(), z.len(), "action buffer length for {} observations", z.len() / ACT_DIM);
        for (a, &z) in actions.iter_mut().zip(z) {
            *a = head.mean_and_slope(z).0;
        }
    }

    /// [`Policy::sample`] for one step of `B` environments of any policy,
    /// stepping a recurrent policy's states in `state` as
    /// [`Policy::act_deterministic_step`] does. With an empty `state` a
    /// feed-forward policy draws exactly what [`Policy::sample`] draws.
    ///
    /// # Panics
    /// If the lengths do not describe the same batch.
    pub fn sample_step(&mut self, obs: &[T], state: &mut [T], rng: &mut Rng, actions: &mut [T], logprobs: &mut [T]) {
        self.mean_step(obs, state, actions);
        self.add_noise(rng, actions, logprobs);
    }

    /// Exploration noise correlated in time (`ppo.exploration_correlation`
    /// = `rho`) added to the means of one step in `actions` (from
    /// [`Policy::mean_step`]): `noise` holds each sample's standard-normal
    /// draws (`B × ACT_DIM`), which become `rho·n + sqrt(1 − rho²)·ξ`, or a
    /// fresh `ξ` where `fresh[b]` is set (an episode start; the flags are
    /// cleared), and the actions are `mean + σ·n` with the Gaussian
    /// log-probability of one step. The `ξ` are taken from `rng` in
    /// sample-major order, as [`Policy::sample`] takes them, so `rho` = 0
    /// draws what [`Policy::add_noise`] draws.
    ///
    /// # Panics
    /// If the lengths do not describe the same batch.
    pub fn add_correlated_noise(
        &self,
        rho: T,
        noise: &mut [T],
        fresh: &mut [bool],
        rng: &mut Rng,
        actions: &mut [T],
        logprobs: &mut [T],
    ) {
        assert_eq!(noise.len(), actions.len(), "noise buffer length");
        assert_eq!(fresh.len() * ACT_DIM, actions.len(), "fresh flags length");
        let keep = (T::ONE - rho * rho).sqrt();
        self.add_noise_by(rng, actions, logprobs, |k, xi| {
            let n = if fresh[k / ACT_DIM] { xi } else { rho * noise[k] + keep * xi };
            noise[k] = n;
            n
        });
        fresh.fill(false);
    }

    /// The mean actions of one step of any policy, stepping a recurrent
    /// policy's states in `state` (empty for a feed-forward one): the first
    /// half of [`Policy::sample_step`], whose second is
    /// [`Policy::add_noise`].
    pub fn mean_step(&mut self, obs: &[T], state: &mut [T], actions: &mut [T]) {
        if self.gru.is_none() {
            assert!(state.is_empty(), "a feed-forward policy keeps no state");
            self.act_deterministic(obs, actions);
        } else {
            self.act_deterministic_step(obs, state, actions);
        }
    }

    /// Log-probabilities (`[t][s]`) of given actions (`[t][s][ACT_DIM]`)
    /// along `S` sequences of a recurrent policy, as
    /// `forward_z_seq` takes them.
    ///
    /// # Panics
    /// If the policy is not recurrent or the lengths do not match.
    pub fn log_prob_seq(&mut self, obs: &[T], h0: &[T], resets: &[bool], actions: &[T], logprobs: &mut [T]) {
        let head = self.head;
        let log_std: [T; ACT_DIM] = self.log_std().try_into().expect("log_std has ACT_DIM values");
        let z = self.forward_z_seq(obs, h0, resets);
        assert_eq!(actions.len(), z.len(), "action length for {} observations", z.len() / ACT_DIM);
        assert_eq!(logprobs.len() * ACT_DIM, z.len(), "log-prob buffer length");
        for ((z, a), lp) in z.chunks_exact(ACT_DIM).zip(actions.chunks_exact(ACT_DIM)).zip(logprobs.iter_mut()) {
            let mean: [T; ACT_DIM] = std::array::from_fn(|d| head.mean_and_slope(z[d]).0);
            *lp = gaussian_log_prob(a, &mean, &log_std);
        }
    }

    /// The deterministic action, which is the mean, for a batch of
    /// observations (`obs`: `B × obs_dim`, `actions`: `B × ACT_DIM`). Makes no
    /// allocation once the buffers have seen a batch this large.
    ///
    /// # Panics
    /// If the lengths do not describe the same batch.
    pub fn act_deterministic(&mut self, obs: &[T], actions: &mut [T]) {
        let head = self.head;
        let z = self.forward_z(obs);
        assert_eq!(actions.len(), z.len(), "action buffer length for {} observations", z.len() / ACT_DIM);
        for (a, &z) in actions.iter_mut().zip(z) {
            *a = head.mean_and_slope(z).0;
        }
    }

    /// Samples `a = mean + σ·n`, `n ~ N(0, 1)`, for a batch of observations,
    /// and writes the actions (unclipped, `B × ACT_DIM`) and their
    /// log-probabilities (`B`). The `B × ACT_DIM` normal draws are taken from
    /// `rng` in sample-major order. Clipping to [0, 1] is the environment's
    /// business; the log-probability is of the unclipped sample, as PPO needs.
    ///
    /// # Panics
    /// If the lengths do not describe the same batch.
    pub fn sample(&mut self, obs: &[T], rng: &mut Rng, actions: &mut [T], logprobs: &mut [T]) {
        self.act_deterministic(obs, actions);
        self.add_noise(rng, actions, logprobs);
    }

    /// Turns the means in `actions` into samples `mean + σ·n` and writes
    /// their log-probabilities, the draws taken from `rng` in sample-major
    /// order.
    pub fn add_noise(&self, rng: &mut Rng, actions: &mut [T], logprobs: &mut [T]) {
        self.add_noise_by(rng, actions, logprobs, |_, xi| xi);
    }

    /// [`Policy::add_noise`] with each action value's standard-normal draw
    /// `ξ` turned into the noise `n = draw(k, ξ)` it moves by, `k` the
    /// value's index in `actions`.
    fn add_noise_by(&self, rng: &mut Rng, actions: &mut [T], logprobs: &mut [T], mut draw: impl FnMut(usize, T) -> T) {
        assert_eq!(logprobs.len() * ACT_DIM, actions.len(), "log-prob buffer length");
        let log_std: [T; ACT_DIM] = self.log_std().try_into().expect("log_std has ACT_DIM values");
        let std = log_std.map(|s| s.exp());
        let mut mean = [T::ZERO; ACT_DIM];
        for (b, (a, lp)) in actions.chunks_exact_mut(ACT_DIM).zip(logprobs.iter_mut()).enumerate() {
            mean.copy_from_slice(a);
            for (d, (a, &s)) in a.iter_mut().zip(&std).enumerate() {
                *a += s * draw(b * ACT_DIM + d, T::sample_standard_normal(rng));
            }
            *lp = gaussian_log_prob(a, &mean, &log_std);
        }
    }

    /// Log-probabilities (`B`) of given actions (`B × ACT_DIM`) at the given
    /// observations (`B × obs_dim`).
    ///
    /// # Panics
    /// If the lengths do not describe the same batch.
    pub fn log_prob(&mut self, obs: &[T], actions: &[T], logprobs: &mut [T]) {
        let head = self.head;
        let log_std: [T; ACT_DIM] = self.log_std().try_into().expect("log_std has ACT_DIM values");
        let z = self.forward_z(obs);
        assert_eq!(actions.len(), z.len(), "action length for {} observations", z.len() / ACT_DIM);
        assert_eq!(logprobs.len() * ACT_DIM, z.len(), "log-prob buffer length");
        for ((z, a), lp) in z.chunks_exact(ACT_DIM).zip(actions.chunks_exact(ACT_DIM)).zip(logprobs.iter_mut()) {
            let mean: [T; ACT_DIM] = std::array::from_fn(|d| head.mean_and_slope(z[d]).0);
            *lp = gaussian_log_prob(a, &mean, &log_std);
        }
    }

    /// Entropy of the action distribution, the same for every observation
    /// because the std does not depend on it.
    pub fn entropy(&self) -> T {
        gaussian_entropy(self.log_std())
    }
}

#[cfg(test)]
mod tests;
