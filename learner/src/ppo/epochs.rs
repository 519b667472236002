//! The epochs of one update, CleanRL's inner loops: `update_epochs` passes
//! of shuffled minibatches (whole segments for a recurrent policy), each
//! one step (`step`), stopped early past `target_kl`; on one thread, or
//! with the value net on a second for the whole update (`split`).

use eeac_common::agent::Agent;
use eeac_common::nn::{CapsCoefs, CapsStats, PpoCoefs, PpoLoss};
use eeac_common::seed;
use rand::seq::SliceRandom;

use super::batch::Segments;
use super::split;
use super::step::{Caps, PolicySide, StepResult, ValueSide, gather_policy, one_thread_step};
use super::{CAPS_STREAM, Learner, UpdateStats};
use crate::error::{LearnerError, Result};

impl Learner {
    /// The epochs of one update (CleanRL's inner loops), on one thread or,
    /// with [`Learner::threads`] ≥ 2 and no back-off pending, with the
    /// value net on a second thread for the whole update (`split`), which
    /// may hand it back part-way. All give the same bits: the two
    /// networks' losses, gradients and Adam steps are independent, and the
    /// global gradient norm is `sqrt(0 + s_pi + s_v)` from each network's
    /// own sum of squares on every path.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn epochs(
        &mut self,
        ppo: &eeac_common::train::PpoConfig,
        coefs: &PpoCoefs,
        lr: f64,
        rng: &mut seed::Rng,
        b_inds: &mut [usize],
        stats: &mut UpdateStats,
        minibatches: &mut usize,
    ) -> Result<()> {
        let obs_dim = self.agent.policy.obs_dim();
        let critic_inputs = self.config.obs.critic_inputs();
        let caps_rng = seed::rng(self.config.run.seed, &[CAPS_STREAM, self.updates]);
        let Learner {
            agent,
            loss,
            caps_loss,
            grad_pi,
            grad_v,
            batch,
            threads,
            split_backoff,
            split_failures,
            split_updates,
            split_max_sleeps,
            split_fallback_at,
            ..
        } = self;
        let Agent { policy, value, adam_policy, adam_value, .. } = agent;
        let scheduled = ppo.log_std_final.map(|_| policy.log_std()[0]);
        let mut mb = std::mem::take(&mut batch.mb);
        let caps = Caps {
            coefs: CapsCoefs { temporal_weight: ppo.caps_temporal_weight, spatial_weight: ppo.caps_spatial_weight },
            spatial_std: ppo.caps_spatial_std as f32,
            rng: caps_rng,
            loss: caps_loss,
            sums: CapsStats::default(),
        };
        let mut policy_side = PolicySide {
            policy,
            adam: adam_policy,
            grad: grad_pi,
            loss,
            critic_inputs,
            scheduled_log_std: scheduled,
            caps,
        };
        let mut value_side = ValueSide { value, adam: adam_value, grad: grad_v, loss: PpoLoss::new() };
        let outcome = if *threads >= 2 && *split_backoff == 0 {
            let exchange = split::Exchange::default();
            let batch = &*batch;
            let (outcome, fell_back, caps_sums) = std::thread::scope(|scope| {
                let x = &exchange;
                let max_grad_norm = ppo.max_grad_norm;
                let worker = scope.spawn(move || {
                    split::value_thread(x, &mut value_side, batch, obs_dim, coefs, max_grad_norm, lr);
                    value_side
                });
                // Stops the value thread if this one leaves early.
                let guard = split::StopOnDrop::new(x);
                let mut main = split::MainSide {
                    x,
                    pi: policy_side,
                    mb: std::mem::take(&mut mb),
                    batch,
                    obs_dim,
                    max_grad_norm,
                    log_std_min: ppo.log_std_min,
                    lr,
                    sent: 0,
                    pending: None,
                };
                let mut worker = Some(worker);
                // The value net, once handed back.
                let mut alone: Option<ValueSide<'_>> = None;
                let mut done = 0usize;
                let mut step = |mb_inds: &[usize]| -> StepResult {
                    let forced = *split_fallback_at == Some(done);
                    done += 1;
                    if alone.is_none() && (x.sleeps() > *split_max_sleeps || forced) {
                        // The partner keeps losing its core: finish on this
                        // thread, with the same bits.
                        main.finish();
                        let handle = worker.take().expect("the value thread runs until handed back");
                        alone = Some(handle.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)));
                    }
                    match alone.as_mut() {
                        None => main.step(mb_inds, coefs),
                        Some(v) => {
                            gather_policy(&mut main.mb, batch, obs_dim, mb_inds, &mut main.pi.caps);
                            one_thread_step(ppo, coefs, lr, &main.mb, &mut main.pi, v)
                        }
                    }
                };
                let outcome = epoch_loop(ppo, rng, b_inds, batch.segments.as_ref(), stats, minibatches, &mut step);
                let fell_back = alone.is_some();
                if outcome.is_ok() {
                    if !fell_back {
                        main.finish();
                    }
                    guard.disarm();
                }
                mb = main.mb;
                (outcome, fell_back, main.pi.caps.sums)
            });
            // After a fallback, one thread for 2, 4, ... 64 updates before
            // two are tried again.
            if fell_back {
                *split_failures = (*split_failures + 1).min(6);
                *split_backoff = 1 << *split_failures;
            } else {
                *split_failures = 0;
            }
            *split_updates += u64::from(!fell_back);
            (outcome, caps_sums)
        } else {
            *split_backoff = split_backoff.saturating_sub(1);
            let mut step = |mb_inds: &[usize]| -> StepResult {
                gather_policy(&mut mb, batch, obs_dim, mb_inds, &mut policy_side.caps);
                one_thread_step(ppo, coefs, lr, &mb, &mut policy_side, &mut value_side)
            };
            let segments = batch.segments.as_ref();
            (epoch_loop(ppo, rng, b_inds, segments, stats, minibatches, &mut step), policy_side.caps.sums)
        };
        let (outcome, caps_sums) = outcome;
        stats.caps_temporal += caps_sums.temporal;
        stats.caps_spatial += caps_sums.spatial;
        batch.mb = mb;
        outcome
    }
}

/// The epochs and minibatches of one update around `step`, which runs one
/// minibatch (its indices) and returns its stats and gradient norm, or what
/// diverged. With `segments`, `b_inds` are segments, drawn
/// `minibatch_size / bptt_steps` at a time and handed to `step` as their
/// samples, time-major.
fn epoch_loop(
    ppo: &eeac_common::train::PpoConfig,
    rng: &mut seed::Rng,
    b_inds: &mut [usize],
    segments: Option<&Segments>,
    stats: &mut UpdateStats,
    minibatches: &mut usize,
    step: &mut dyn FnMut(&[usize]) -> StepResult,
) -> Result<()> {
    let per_minibatch = segments.map_or(ppo.minibatch_size, |s| (ppo.minibatch_size / s.steps).max(1));
    let mut samples = Vec::new();
    for epoch in 0..ppo.update_epochs {
        b_inds.shuffle(rng);
        let mut epoch_kl = 0.0;
        let mut epoch_mbs = 0usize;
        for (m, mb_draws) in b_inds.chunks(per_minibatch).enumerate() {
            let mb_inds = match segments {
                None => mb_draws,
                Some(seg) => {
                    seg.samples(mb_draws, &mut samples);
                    &samples[..]
                }
            };
            let (s, norm) = step(mb_inds).map_err(|what| LearnerError::Diverged { epoch, minibatch: m, what })?;
            stats.value_loss += s.v_loss;
            stats.policy_loss += s.pg_loss;
            stats.entropy += s.entropy_loss;
            stats.old_approx_kl += s.old_approx_kl;
            stats.approx_kl += s.approx_kl;
            stats.clipfrac += s.clipfrac;
            stats.grad_norm += norm;
            epoch_kl += s.approx_kl;
            epoch_mbs += 1;
            *minibatches += 1;
        }
        stats.epochs = epoch + 1;
        if let Some(target) = ppo.target_kl
            && epoch_kl / epoch_mbs.max(1) as f64 > target
        {
            break;
        }
    }
    Ok(())
}
