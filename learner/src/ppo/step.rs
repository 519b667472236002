//! One minibatch step: what each network brings to it (`PolicySide`,
//! `ValueSide`), the policy's loss with the CAPS terms, the global
//! gradient-norm clip and the Adam steps with the projections that follow
//! them. The one-thread path runs a step whole (`one_thread_step`); `split`
//! runs the same pieces on two threads, in the same order.

use eeac_common::nn::{
    Adam, CapsCoefs, CapsLoss, CapsStats, Policy, PpoCoefs, PpoLoss, PpoLossStats, Value, clip_grad_norm,
};
use eeac_common::seed;

use super::batch::{Batch, MinibatchBuffers};

/// One minibatch step's stats and gradient norm, or what diverged.
pub(super) type StepResult = std::result::Result<(PpoLossStats, f64), &'static str>;

/// The policy's state during an update.
pub(super) struct PolicySide<'a> {
    pub(super) policy: &'a mut Policy<f32>,
    pub(super) adam: &'a mut Adam<f32>,
    pub(super) grad: &'a mut [f32],
    pub(super) loss: &'a mut PpoLoss<f32>,
    /// Inputs the policy must not read (`obs.critic_actuator_noise`).
    pub(super) critic_inputs: std::ops::Range<usize>,
    /// The update's `log_std` when it is a schedule (`ppo.log_std_final`),
    /// not learned.
    pub(super) scheduled_log_std: Option<f32>,
    /// The CAPS regulariser of the policy loss.
    pub(super) caps: Caps<'a>,
}

/// The CAPS regulariser during an update: its settings, its perturbation
/// stream and its running sums.
pub(super) struct Caps<'a> {
    pub(super) coefs: CapsCoefs,
    /// `ppo.caps_spatial_std`.
    pub(super) spatial_std: f32,
    /// Perturbations of the spatial term, drawn on the policy's thread in
    /// minibatch order, so one thread and two draw the same.
    pub(super) rng: seed::Rng,
    pub(super) loss: &'a mut CapsLoss<f32>,
    /// The terms summed over the update's minibatches.
    pub(super) sums: CapsStats,
}

/// Gathers the samples `mb_inds` for the policy's side: the PPO inputs and,
/// when the regulariser is on, its inputs.
pub(super) fn gather_policy(
    mb: &mut MinibatchBuffers,
    b: &Batch,
    obs_dim: usize,
    mb_inds: &[usize],
    caps: &mut Caps<'_>,
) {
    mb.gather(b, obs_dim, mb_inds);
    if caps.coefs.is_on() {
        mb.gather_caps(b, obs_dim, mb_inds, &caps.coefs, caps.spatial_std, &mut caps.rng);
    }
}

/// The policy's part of one minibatch's loss: the PPO surrogate and entropy
/// (`PpoLoss::policy_part`), then the CAPS terms, whose gradient is added to
/// the policy's and whose weighted sum is added to the loss.
pub(super) fn policy_loss(pi: &mut PolicySide<'_>, mb: &MinibatchBuffers, coefs: &PpoCoefs) -> PpoLossStats {
    let mut s = pi.loss.policy_part(pi.policy, &mb.view(), coefs, pi.grad);
    if pi.caps.coefs.is_on() {
        let caps = pi.caps.loss.add_gradient(pi.policy, &mb.caps_view(), &pi.caps.coefs, pi.grad);
        s.loss += caps.weighted(&pi.caps.coefs);
        pi.caps.sums.temporal += caps.temporal;
        pi.caps.sums.spatial += caps.spatial;
    }
    s
}

/// The value net's state during an update (the second thread's, if any).
pub(super) struct ValueSide<'a> {
    pub(super) value: &'a mut Value<f32>,
    pub(super) adam: &'a mut Adam<f32>,
    pub(super) grad: &'a mut [f32],
    pub(super) loss: PpoLoss<f32>,
}

/// One minibatch step on this thread, both networks, on the gathered `mb`.
pub(super) fn one_thread_step(
    ppo: &eeac_common::train::PpoConfig,
    coefs: &PpoCoefs,
    lr: f64,
    mb: &MinibatchBuffers,
    pi: &mut PolicySide<'_>,
    v: &mut ValueSide<'_>,
) -> StepResult {
    let s = policy_loss(pi, mb, coefs);
    let v_loss = v.loss.value_part(v.value, &mb.view(), coefs, v.grad);
    finish_step(ppo, lr, pi, v, s.with_value_loss(v_loss, coefs))
}

/// The rest of one minibatch step once both halves of the loss are in:
/// the global gradient-norm clip and Adam on both networks. Returns the
/// stats and the gradient norm before clipping, or what diverged.
fn finish_step(
    ppo: &eeac_common::train::PpoConfig,
    lr: f64,
    pi: &mut PolicySide<'_>,
    v: &mut ValueSide<'_>,
    s: PpoLossStats,
) -> StepResult {
    if !s.loss.is_finite() {
        return Err("the loss");
    }
    mask_policy_grads(pi);
    let norm = clip_grad_norm(&mut [&mut pi.grad[..], &mut v.grad[..]], ppo.max_grad_norm);
    if !norm.is_finite() {
        return Err("the gradient norm");
    }
    policy_adam_step(pi, ppo.log_std_min, lr);
    v.adam.step(v.value.params_mut(), v.grad, lr);
    Ok((s, norm))
}

/// Drops the policy's gradient on what it does not learn, before the norm
/// clip counts it: the weights of critic-only inputs, which stay invisible
/// to the policy, and a scheduled `log_std`, which the learner sets between
/// updates.
pub(super) fn mask_policy_grads(pi: &mut PolicySide<'_>) {
    pi.policy.mask_input_grads(pi.grad, pi.critic_inputs.clone());
    if pi.scheduled_log_std.is_some() {
        pi.grad[pi.policy.log_std_range()].fill(0.0);
    }
}

/// The policy's Adam step on its (clipped) gradient, with the projections
/// that follow it.
pub(super) fn policy_adam_step(pi: &mut PolicySide<'_>, log_std_min: Option<f64>, lr: f64) {
    pi.adam.step(pi.policy.params_mut(), pi.grad, lr);
    if let Some(floor) = log_std_min {
        // Projected step: `log_std` never falls below the floor.
        let range = pi.policy.log_std_range();
        let floor = floor as f32;
        for s in &mut pi.policy.params_mut()[range] {
            *s = s.max(floor);
        }
    }
    // Projections: Adam's update of a weight whose gradient is zero is zero
    // only while its moments are, and the invariants should not rest on that.
    pi.policy.blind_inputs(pi.critic_inputs.clone());
    if let Some(log_std) = pi.scheduled_log_std {
        pi.policy.set_log_std(log_std);
    }
}
