//! Neural networks of the PPO agent: a small MLP with a hand-written
//! backward pass, the Gaussian policy and the value function, Adam, and the
//! PPO minibatch loss with its exact gradient.
//!
//! Everything here is pure, deterministic and single-threaded: the same
//! parameters and inputs give the same outputs bit for bit, and every random
//! draw comes from an explicit [`crate::seed::Rng`].
//!
//! # Layout conventions
//!
//! - Batches are **sample-major** slices: a batch of `B` observations is a
//!   `&[T]` of `B * OBS_DIM` values with sample `b` at `[b * OBS_DIM..]`, the
//!   same layout [`crate::env::VecEnv`] uses; actions are `B * ACT_DIM`,
//!   per-sample scalars (log-probabilities, values) are `B`.
//! - Parameters of a network live in **one flat `Vec`**, so Adam, the
//!   gradient-norm clip and serialisation work on plain slices. An [`Mlp`]
//!   stores its layers in order from the input; each layer is its weights
//!   row-major `[out][in]` (`W[j][i]` at `weights.start + j * n_in + i`)
//!   followed by its bias `[out]` ([`Mlp::layer_ranges`]).
//! - The [`Policy`]'s flat parameters are its MLP's (`obs_dim` → 32 → 32 →
//!   4; with the paper's 7 inputs, 1444 values) followed by `log_std` (4
//!   values, [`Policy::log_std_range`]), 1448 in all ([`POLICY_NUM_PARAMS`];
//!   [`policy_num_params`] for other widths). The [`Value`] net is `obs_dim`
//!   → 32 → 32 → 1, 1345 values with 7 inputs ([`VALUE_NUM_PARAMS`]).
//!   Gradients use the same layouts.
//! - A recurrent policy ([`Policy::with_gru`]) has a [`Gru`] of `H` units
//!   as its input layer: its flat parameters are its MLP's (`H` → 32 → 4),
//!   then the GRU's ([`Gru::ranges`]), then `log_std`
//!   ([`recurrent_policy_num_params`]). It trains on minibatches of whole
//!   sequences, time-major, each with the state it starts from
//!   ([`Sequences`]).
//!
//! # Precision
//!
//! The maths is generic over a small float trait, [`Real`], implemented for
//! `f32` (training and inference) and `f64` (the finite-difference gradient
//! checks in the tests run the very same forward and backward code in double
//! precision). The `f32` hidden activation is [`fast_tanh`], a rational
//! approximation about five times faster than glibc's `tanhf`; the `f64` one
//! is the exact `tanh`.
//!
//! # Kernel paths
//!
//! The dense passes and Adam run on a [`Kernel`] path picked at run time:
//! `portable` everywhere, `avx2` or `avx512` where the CPU has them
//! (explicit `f32` vectors, fused multiply-adds), `neon` on aarch64. One
//! binary runs on any CPU of its architecture. The same path gives the same
//! bits, every time; fused paths differ from `portable` in the last bits
//! (see [`Kernel`] for what differs and the tolerance the tests hold them
//! to). The process-wide path is [`Kernel::active`]; the `eeac` binary sets
//! it from `EEAC_KERNEL`.
//!
//! # One PPO gradient step
//!
//! ```
//! use eeac_common::nn::{Adam, Head, Minibatch, Policy, PpoCoefs, PpoLoss, Value, clip_grad_norm};
//! use eeac_common::seed;
//!
//! let mut rng = seed::rng(1, &[0]);
//! let mut policy = Policy::<f32>::new(Head::Sigmoid, 7, -1.6, &mut rng);
//! let mut value = Value::<f32>::new(7, &mut rng);
//! let (mut adam_pi, mut adam_v) = (Adam::new(policy.params().len()), Adam::new(value.params().len()));
//! let mut grad_pi = vec![0.0; policy.params().len()];
//! let mut grad_v = vec![0.0; value.params().len()];
//! let mut ppo = PpoLoss::new();
//!
//! // A minibatch of two samples, gathered by the learner from its rollout buffer.
//! let b_obs = [0.1, -0.2, 0.3, 0.5, 0.5, 0.5, 0.5, 0.0, 0.1, 0.0, 0.4, 0.6, 0.5, 0.5];
//! let b_actions = [0.5, 0.4, 0.6, 0.5, 0.3, 0.5, 0.5, 0.7];
//! let mb = Minibatch {
//!     b_obs: &b_obs,
//!     b_actions: &b_actions,
//!     b_logprobs: &[1.2, 0.9],
//!     b_advantages: &[0.3, -0.1],
//!     b_returns: &[1.0, 0.8],
//!     b_values: &[0.9, 0.7],
//!     seq: None,
//! };
//! let coefs = PpoCoefs { clip_coef: 0.2, vf_coef: 0.5, ent_coef: 0.0, norm_adv: true, clip_vloss: true };
//! let stats = ppo.compute(&mut policy, &mut value, &mb, &coefs, &mut grad_pi, &mut grad_v);
//! let grad_norm = clip_grad_norm(&mut [&mut grad_pi[..], &mut grad_v[..]], 0.5);
//! adam_pi.step(policy.params_mut(), &grad_pi, 1e-4);
//! adam_v.step(value.params_mut(), &grad_v, 1e-4);
//! assert!(stats.loss.is_finite() && grad_norm.is_finite());
//! ```

mod adam;
mod caps;
mod dense;
mod gru;
mod kernel;
mod mlp;
mod policy;
mod ppo;
mod real;
mod tanh;
mod value;

pub use adam::{ADAM_BETA1, ADAM_BETA2, ADAM_EPS, Adam};
pub use caps::{CapsBatch, CapsCoefs, CapsLoss, CapsStats};
pub use gru::{Gru, GruCache, GruRanges};
pub use kernel::{KERNEL_NAMES, Kernel, KernelError, fma_probe};
pub use mlp::{Mlp, MlpCache};
pub use policy::{
    HIDDEN, Head, MAX_GRU_HIDDEN, MAX_POLICY_NUM_PARAMS, POLICY_INIT_GAINS, POLICY_NUM_PARAMS, Policy,
    SIGMOID_PREACT_LIMIT, gaussian_entropy, gaussian_log_prob, obs_dim_of_policy, policy_num_params,
    recurrent_policy_num_params,
};
pub use ppo::{
    Minibatch, NORM_LANES, PpoCoefs, PpoLoss, PpoLossStats, Sequences, clip_grad_norm, grad_sum_of_squares,
    scale_gradients,
};
pub use real::Real;
pub use tanh::{FAST_TANH_CLAMP, fast_tanh};
pub use value::{VALUE_INIT_GAINS, VALUE_NUM_PARAMS, Value, value_num_params};

/// A flat parameter (or optimiser state) slice of the wrong length, for
/// example a checkpoint written for another architecture.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{what}: expected {expected} values, got {got}")]
pub struct ShapeError {
    /// What was being loaded (`policy parameters`, `Adam first moment`, ...).
    pub what: &'static str,
    /// The length the architecture needs.
    pub expected: usize,
    /// The length that was passed.
    pub got: usize,
}

/// Checks that `got` equals `expected`, naming `what` otherwise.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), ShapeError> {
    if expected == got { Ok(()) } else { Err(ShapeError { what, expected, got }) }
}
