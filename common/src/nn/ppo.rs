//! The PPO minibatch loss (Schulman et al. 2017, eq. 7 and 9) with its exact
//! gradient, and the global gradient-norm clip.
//!
//! Names and formulas follow CleanRL's `ppo_continuous_action.py` (the
//! block after `for start in range(0, args.batch_size, args.minibatch_size)`)
//! line by line, so the two can be read side by side. Where the loss has a
//! kink (`torch.max`, `torch.clamp`), the gradient is the one PyTorch's
//! autograd gives: `clamp` passes the gradient where `lo ≤ x ≤ hi`
//! (inclusive), and `max(a, b)` sends it to the larger argument, half to
//! each on a tie (PyTorch `derivatives.yaml`, `maximum`).

use super::policy::{Policy, clamp, gaussian_entropy};
use super::real::Real;
use super::value::Value;
use crate::env::ACT_DIM;

/// The loss's coefficients, named as CleanRL's arguments.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PpoCoefs {
    /// Surrogate clipping ε; also the value-clipping range (spec: 0.2).
    pub clip_coef: f64,
    /// Weight of the value loss (CleanRL default 0.5).
    pub vf_coef: f64,
    /// Weight of the entropy bonus (spec: 0).
    pub ent_coef: f64,
    /// Normalise the advantages per minibatch: `(A − mean) / (std + 1e-8)`,
    /// with the unbiased std as `torch.Tensor.std`.
    pub norm_adv: bool,
    /// Use CleanRL's clipped value loss, `0.5 · mean(max(unclipped, clipped))`,
    /// instead of `0.5 · mean((V − R)²)`.
    pub clip_vloss: bool,
}

/// One minibatch, gathered (`b_obs[mb_inds]`, ...) by the learner into
/// contiguous slices. `B` samples; all slices sample-major.
///
/// For a recurrent policy the minibatch is made of `S` whole sequences of
/// `L` steps (`B = L · S`), every slice time-major (`[t][s]`, sample
/// `t · S + s` is step `t` of sequence `s`), and [`Minibatch::seq`] holds
/// the states the sequences start from and where their episodes end.
#[derive(Clone, Copy, Debug)]
pub struct Minibatch<'a, T = f32> {
    /// Observations, `B × obs_dim`.
    pub b_obs: &'a [T],
    /// The actions taken, unclipped as sampled, `B × ACT_DIM`.
    pub b_actions: &'a [T],
    /// Their log-probabilities under the policy that sampled them, `B`.
    pub b_logprobs: &'a [T],
    /// GAE advantages, `B` (normalised here if `norm_adv`).
    pub b_advantages: &'a [T],
    /// Returns (advantages + old values), the value target, `B`.
    pub b_returns: &'a [T],
    /// Value estimates at rollout time, `B` (for the clipped value loss).
    pub b_values: &'a [T],
    /// The sequences of a recurrent policy's minibatch; `None` for a
    /// feed-forward policy, whose samples are independent.
    pub seq: Option<Sequences<'a, T>>,
}

/// What a recurrent policy needs of a minibatch of `S` sequences beyond
/// the samples: truncated backpropagation through time starts each
/// sequence from the state the actor's policy had there, and stops there.
#[derive(Clone, Copy, Debug)]
pub struct Sequences<'a, T = f32> {
    /// The state each sequence starts from, `[s][H]`, as the actor stored it.
    pub h0: &'a [T],
    /// `resets[t · S + s]`: sequence `s`'s state is zeroed before step `t`
    /// (its episode ended at step `t − 1`), `B` flags.
    pub resets: &'a [bool],
}

/// The loss and its diagnostics for one minibatch, named as CleanRL logs them
/// (`losses/policy_loss` is `pg_loss`, and so on).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoLossStats {
    /// `pg_loss − ent_coef · entropy_loss + vf_coef · v_loss`, what the
    /// gradients are of.
    pub loss: f64,
    /// Clipped surrogate: `mean(max(−A·ratio, −A·clip(ratio, 1 − ε, 1 + ε)))`.
    pub pg_loss: f64,
    /// Value loss (already including its factor 0.5).
    pub v_loss: f64,
    /// Mean entropy of the action distribution.
    pub entropy_loss: f64,
    /// `mean((ratio − 1) − log ratio)`, the k3 estimator of KL(old ‖ new)
    /// (Schulman, "Approximating KL divergence", 2020).
    pub approx_kl: f64,
    /// `mean(−log ratio)`, the k1 estimator.
    pub old_approx_kl: f64,
    /// Fraction of samples with `|ratio − 1| > clip_coef`.
    pub clipfrac: f64,
}

/// Scratch space of the loss, kept between calls so that a warmed-up loss
/// makes no allocation.
#[derive(Clone, Debug, Default)]
pub struct PpoLoss<T = f32> {
    /// `mb_advantages`, normalised or not.
    mb_advantages: Vec<T>,
    /// dL/d(newlogprob), one per sample.
    d_logprob: Vec<T>,
    /// dL/d(policy MLP output), `B × ACT_DIM`.
    d_z: Vec<T>,
    /// dL/d(newvalue), one per sample.
    d_value: Vec<T>,
}

impl<T: Real> PpoLoss<T> {
    /// Empty scratch space; the first call sizes it.
    pub fn new() -> Self {
        PpoLoss { mb_advantages: Vec::new(), d_logprob: Vec::new(), d_z: Vec::new(), d_value: Vec::new() }
    }

    /// Evaluates the PPO loss of `policy` and `value` on `mb` and **writes**
    /// (does not add) its gradient with respect to the policy's flat
    /// parameters (`log_std` included) into `grad_policy` and with respect
    /// to the value net's into `grad_value`.
    ///
    /// Leaves the policy's and value net's parameters untouched. For
    /// `norm_adv` with a single-sample minibatch, where torch's unbiased std
    /// is NaN, the std is taken as 0, so the advantage becomes 0 rather than
    /// NaN.
    ///
    /// The two networks' parts are independent: this is
    /// [`PpoLoss::policy_part`] then [`PpoLoss::value_part`], which may as
    /// well run on two threads (each with its own `PpoLoss`) with the same
    /// result bit for bit.
    ///
    /// # Panics
    /// If the minibatch slices do not describe the same `B ≥ 1` samples, or
    /// a gradient slice has the wrong length.
    pub fn compute(
        &mut self,
        policy: &mut Policy<T>,
        value: &mut Value<T>,
        mb: &Minibatch<'_, T>,
        coefs: &PpoCoefs,
        grad_policy: &mut [T],
        grad_value: &mut [T],
    ) -> PpoLossStats {
        assert_eq!(value.mlp.input_dim(), policy.obs_dim(), "value and policy observation widths");
        let stats = self.policy_part(policy, mb, coefs, grad_policy);
        let v_loss = self.value_part(value, mb, coefs, grad_value);
        stats.with_value_loss(v_loss, coefs)
    }

    /// The policy's half of [`PpoLoss::compute`]: the clipped surrogate and
    /// the entropy bonus, with their gradient written into `grad_policy`.
    /// The returned stats have `v_loss` 0 (see
    /// [`PpoLossStats::with_value_loss`]).
    ///
    /// # Panics
    /// If the minibatch's policy slices do not describe the same `B ≥ 1`
    /// samples, or `grad_policy` has the wrong length.
    pub fn policy_part(
        &mut self,
        policy: &mut Policy<T>,
        mb: &Minibatch<'_, T>,
        coefs: &PpoCoefs,
        grad_policy: &mut [T],
    ) -> PpoLossStats {
        let batch = mb.b_logprobs.len();
        assert!(batch > 0, "empty minibatch");
        assert_eq!(mb.b_obs.len(), batch * policy.obs_dim(), "b_obs length");
        assert_eq!(mb.b_actions.len(), batch * ACT_DIM, "b_actions length");
        assert_eq!(mb.b_advantages.len(), batch, "b_advantages length");
        assert_eq!(grad_policy.len(), policy.params.len(), "grad_policy length");

        let n = T::from_f64(batch as f64);
        let inv_n = T::ONE / n;
        let clip_coef = T::from_f64(coefs.clip_coef);
        let (ratio_lo, ratio_hi) = (T::ONE - clip_coef, T::ONE + clip_coef);
        let half = T::from_f64(0.5);
        // mb_advantages = (mb_advantages - mean) / (std + 1e-8), unbiased std.
        self.mb_advantages.clear();
        self.mb_advantages.extend_from_slice(mb.b_advantages);
        if coefs.norm_adv {
            let mean = self.mb_advantages.iter().fold(T::ZERO, |s, &a| s + a) * inv_n;
            let sq = self.mb_advantages.iter().fold(T::ZERO, |s, &a| s + (a - mean) * (a - mean));
            let std = if batch > 1 { (sq / (n - T::ONE)).sqrt() } else { T::ZERO };
            let scale = T::ONE / (std + T::from_f64(1e-8));
            for a in &mut self.mb_advantages {
                *a = (*a - mean) * scale;
            }
        }

        // Policy forward: newlogprob of b_actions, and the surrogate.
        let head = policy.head;
        let log_std: [T; ACT_DIM] = policy.log_std().try_into().expect("log_std has ACT_DIM values");
        let inv_var = log_std.map(|s| (-(s + s)).exp());
        let half_ln_2pi = T::from_f64(0.5 * (2.0 * std::f64::consts::PI).ln());
        self.d_logprob.resize(batch, T::ZERO);
        self.d_z.resize(batch * ACT_DIM, T::ZERO);
        let mut g_log_std = [T::ZERO; ACT_DIM];
        let (mut pg_loss, mut approx_kl, mut old_approx_kl, mut clipped) = (0.0, 0.0, 0.0, 0usize);
        let z = match mb.seq {
            None => policy.forward_z(mb.b_obs),
            Some(seq) => {
                assert_eq!(seq.resets.len(), batch, "resets length");
                policy.forward_z_seq(mb.b_obs, seq.h0, seq.resets)
            }
        };
        for b in 0..batch {
            let z_b = &z[b * ACT_DIM..(b + 1) * ACT_DIM];
            let a_b = &mb.b_actions[b * ACT_DIM..(b + 1) * ACT_DIM];
            let mut mean = [T::ZERO; ACT_DIM];
            let mut slope = [T::ZERO; ACT_DIM];
            let mut newlogprob = T::ZERO;
            for d in 0..ACT_DIM {
                (mean[d], slope[d]) = head.mean_and_slope(z_b[d]);
                let diff = a_b[d] - mean[d];
                // Same expression as `gaussian_log_prob`, term by term.
                newlogprob += -half * diff * diff * inv_var[d] - log_std[d] - half_ln_2pi;
            }
            let logratio = newlogprob - mb.b_logprobs[b];
            let ratio = logratio.exp();
            old_approx_kl += (-logratio).to_f64();
            approx_kl += ((ratio - T::ONE) - logratio).to_f64();
            if (ratio - T::ONE).abs() > clip_coef {
                clipped += 1;
            }

            // pg_loss = max(pg_loss1, pg_loss2), pg_loss1 = -A·ratio,
            // pg_loss2 = -A·clamp(ratio, 1 - ε, 1 + ε).
            let adv = self.mb_advantages[b];
            let pg_loss1 = -adv * ratio;
            let pg_loss2 = -adv * clamp(ratio, ratio_lo, ratio_hi);
            let inside = ratio >= ratio_lo && ratio <= ratio_hi;
            let g1 = -adv;
            let g2 = if inside { -adv } else { T::ZERO };
            let (pg, d_ratio) = max_with_grad(pg_loss1, g1, pg_loss2, g2);
            pg_loss += pg.to_f64();
            // d ratio / d newlogprob = ratio; the mean over the batch gives 1/B.
            let d_logprob = d_ratio * ratio * inv_n;
            self.d_logprob[b] = d_logprob;

            // d newlogprob / d mean_d = (a - mean)/σ², d / d log_std_d = (a - mean)²/σ² - 1.
            for d in 0..ACT_DIM {
                let diff = a_b[d] - mean[d];
                let scaled = diff * inv_var[d];
                self.d_z[b * ACT_DIM + d] = d_logprob * scaled * slope[d];
                g_log_std[d] += d_logprob * (scaled * diff - T::ONE);
            }
        }
        let pg_loss = pg_loss / batch as f64;

        // entropy_loss = entropy.mean(); d entropy / d log_std_d = 1.
        let entropy_loss = gaussian_entropy(&log_std).to_f64();
        let ent_coef = T::from_f64(coefs.ent_coef);
        for g in &mut g_log_std {
            *g -= ent_coef;
        }

        grad_policy.fill(T::ZERO);
        let log_std_range = policy.log_std_range();
        grad_policy[log_std_range].copy_from_slice(&g_log_std);
        policy.backward_z(&self.d_z, grad_policy);

        PpoLossStats {
            loss: pg_loss - coefs.ent_coef * entropy_loss,
            pg_loss,
            v_loss: 0.0,
            entropy_loss,
            approx_kl: approx_kl / batch as f64,
            old_approx_kl: old_approx_kl / batch as f64,
            clipfrac: clipped as f64 / batch as f64,
        }
    }

    /// The value net's half of [`PpoLoss::compute`]: returns the value loss
    /// and writes the gradient of `vf_coef` times it into `grad_value`.
    ///
    /// # Panics
    /// If `b_obs`, `b_returns` and `b_values` do not describe the same
    /// `B ≥ 1` samples, or `grad_value` has the wrong length.
    pub fn value_part(
        &mut self,
        value: &mut Value<T>,
        mb: &Minibatch<'_, T>,
        coefs: &PpoCoefs,
        grad_value: &mut [T],
    ) -> f64 {
        let batch = mb.b_returns.len();
        assert!(batch > 0, "empty minibatch");
        assert_eq!(mb.b_obs.len(), batch * value.mlp.input_dim(), "b_obs length");
        assert_eq!(mb.b_values.len(), batch, "b_values length");
        assert_eq!(grad_value.len(), value.params.len(), "grad_value length");
        let inv_n = T::ONE / T::from_f64(batch as f64);
        let clip_coef = T::from_f64(coefs.clip_coef);
        let half = T::from_f64(0.5);

        // Value loss.
        let vf_coef = T::from_f64(coefs.vf_coef);
        self.d_value.resize(batch, T::ZERO);
        let mut v_loss = 0.0;
        let newvalue = value.forward_cached(mb.b_obs);
        for b in 0..batch {
            let (nv, ret) = (newvalue[b], mb.b_returns[b]);
            let (v_loss_b, d_nv) = if coefs.clip_vloss {
                // v_loss_unclipped = (newvalue - b_returns)²
                // v_clipped = b_values + clamp(newvalue - b_values, -ε, ε)
                // v_loss_clipped = (v_clipped - b_returns)²
                let old = mb.b_values[b];
                let delta = nv - old;
                let v_clipped = old + clamp(delta, -clip_coef, clip_coef);
                let inside = delta >= -clip_coef && delta <= clip_coef;
                let unclipped = (nv - ret) * (nv - ret);
                let clipped_sq = (v_clipped - ret) * (v_clipped - ret);
                let g_unclipped = (nv - ret) + (nv - ret);
                let g_clipped = if inside { (v_clipped - ret) + (v_clipped - ret) } else { T::ZERO };
                max_with_grad(unclipped, g_unclipped, clipped_sq, g_clipped)
            } else {
                ((nv - ret) * (nv - ret), (nv - ret) + (nv - ret))
            };
            v_loss += v_loss_b.to_f64();
            // v_loss = 0.5 · mean(...), weighted by vf_coef in the total.
            self.d_value[b] = vf_coef * half * d_nv * inv_n;
        }
        let v_loss = 0.5 * v_loss / batch as f64;

        grad_value.fill(T::ZERO);
        value.mlp.backward(&value.params, &mut value.cache, &self.d_value, grad_value);

        v_loss
    }
}

impl PpoLossStats {
    /// These policy-part stats with the value part's `v_loss` added, as
    /// [`PpoLoss::compute`] combines them.
    pub fn with_value_loss(self, v_loss: f64, coefs: &PpoCoefs) -> PpoLossStats {
        PpoLossStats { loss: self.loss + coefs.vf_coef * v_loss, v_loss, ..self }
    }
}

/// `max(a, b)` and its derivative given the derivatives `da`, `db` of the
/// arguments, with PyTorch's rule of splitting the gradient on a tie.
#[inline]
fn max_with_grad<T: Real>(a: T, da: T, b: T, db: T) -> (T, T) {
    if a > b {
        (a, da)
    } else if b > a {
        (b, db)
    } else {
        (a, T::from_f64(0.5) * (da + db))
    }
}

/// Scales the gradients so that their global L2 norm, taken over all the
/// slices together, is at most `max_grad_norm`, and returns the norm before
/// clipping, as `torch.nn.utils.clip_grad_norm_(agent.parameters(), ...)`:
/// the scale is `max_grad_norm / (norm + 1e-6)` when below 1, otherwise the
/// gradients are left as they are.
///
/// The norm is `sqrt(s₀ + s₁ + …)` with `sᵢ` the [`grad_sum_of_squares`] of
/// slice `i`, added in slice order starting from 0, and each slice is then
/// scaled by [`scale_gradients`]. That is exactly what two threads that
/// each own one network compute when they exchange their sums, so an
/// update gives the same bits on one thread or two.
pub fn clip_grad_norm<T: Real>(grads: &mut [&mut [T]], max_grad_norm: f64) -> f64 {
    let squares = grads.iter().fold(0.0, |total, g| total + grad_sum_of_squares(g));
    let norm = squares.sqrt();
    for g in grads.iter_mut() {
        scale_gradients(g, norm, max_grad_norm);
    }
    norm
}

/// The sum of the squares of `grad`, in `f64`, in [`NORM_LANES`]
/// interleaved partial sums (value `i` into sum `i mod NORM_LANES`) that
/// are then added pairwise: a fixed order, so deterministic, that the
/// compiler vectorises (one running sum was a latency-bound chain of 2 800
/// dependent additions per minibatch). Nothing is fused, so every kernel
/// path gives the same bits.
pub fn grad_sum_of_squares<T: Real>(grad: &[T]) -> f64 {
    super::Kernel::active().run(SumOfSquares(grad))
}

/// Scales `grad` by `max_grad_norm / (norm + 1e-6)` if that is below 1
/// (the clip of [`clip_grad_norm`] for a `norm` taken over all the
/// gradients); otherwise leaves it as it is.
pub fn scale_gradients<T: Real>(grad: &mut [T], norm: f64, max_grad_norm: f64) {
    let clip = max_grad_norm / (norm + 1e-6);
    if clip < 1.0 {
        super::Kernel::active().run(Scale { grad, by: T::from_f64(clip) });
    }
}

/// [`grad_sum_of_squares`] as a kernel operation.
struct SumOfSquares<'a, T>(&'a [T]);

impl<T: Real> super::kernel::KernelOp for SumOfSquares<'_, T> {
    type Output = f64;

    #[inline(always)]
    fn run<S: pulp::Simd>(self, _lanes: super::kernel::Lanes<S>) -> f64 {
        let mut acc = [0.0f64; NORM_LANES];
        let (rounds, tail) = self.0.as_chunks::<NORM_LANES>();
        for round in rounds {
            for (a, &v) in acc.iter_mut().zip(round) {
                *a += v.to_f64() * v.to_f64();
            }
        }
        for (a, &v) in acc.iter_mut().zip(tail) {
            *a += v.to_f64() * v.to_f64();
        }
        let mut width = NORM_LANES;
        while width > 1 {
            width /= 2;
            for i in 0..width {
                acc[i] += acc[i + width];
            }
        }
        acc[0]
    }
}

/// The multiplication of [`scale_gradients`] as a kernel operation.
struct Scale<'a, T> {
    grad: &'a mut [T],
    by: T,
}

impl<T: Real> super::kernel::KernelOp for Scale<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<S: pulp::Simd>(self, _lanes: super::kernel::Lanes<S>) {
        for v in self.grad.iter_mut() {
            *v *= self.by;
        }
    }
}

/// Partial sums of [`grad_sum_of_squares`] (a power of two).
pub const NORM_LANES: usize = 8;

#[cfg(test)]
mod tests;
