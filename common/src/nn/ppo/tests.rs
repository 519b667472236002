//! Tests of the PPO loss: every gradient entry against central finite
//! differences in `f64`, the loss components against a plain restatement of
//! CleanRL's formulas, and the gradient-norm clip.

use rand::RngExt;

use super::*;
use crate::nn::{Head, Kernel, Policy, Value};
use crate::observation::BASE_OBS_DIM;
use crate::seed::{self, Rng};

/// Observation width of the tests that do not vary it: the paper's.
const OBS_DIM: usize = BASE_OBS_DIM;

/// Coefficients of the checks: the spec's ε and CleanRL's `vf_coef`, and a
/// non-zero entropy coefficient so that its gradient term is exercised.
const COEFS: PpoCoefs = PpoCoefs { clip_coef: 0.2, vf_coef: 0.5, ent_coef: 0.01, norm_adv: true, clip_vloss: true };

/// An owned minibatch.
struct Batch<T> {
    obs: Vec<T>,
    actions: Vec<T>,
    logprobs: Vec<T>,
    advantages: Vec<T>,
    returns: Vec<T>,
    values: Vec<T>,
}

impl<T: Real> Batch<T> {
    fn view(&self) -> Minibatch<'_, T> {
        Minibatch {
            b_obs: &self.obs,
            b_actions: &self.actions,
            b_logprobs: &self.logprobs,
            b_advantages: &self.advantages,
            b_returns: &self.returns,
            b_values: &self.values,
            seq: None,
        }
    }

    fn cast<U: Real>(&self) -> Batch<U> {
        let c = |v: &[T]| v.iter().map(|x| U::from_f64(x.to_f64())).collect();
        Batch {
            obs: c(&self.obs),
            actions: c(&self.actions),
            logprobs: c(&self.logprobs),
            advantages: c(&self.advantages),
            returns: c(&self.returns),
            values: c(&self.values),
        }
    }
}

/// Networks with every parameter drawn from N(0, 0.4²) (an orthogonal init's
/// 0.01 output gain would leave the policy's hidden-layer gradients tiny) and
/// distinct `log_std`s.
fn random_nets(head: Head, obs_dim: usize, rng: &mut Rng) -> (Policy<f64>, Value<f64>) {
    let mut normal = |n: usize| -> Vec<f64> { (0..n).map(|_| 0.4 * f64::sample_standard_normal(rng)).collect() };
    let mut pi = normal(crate::nn::policy_num_params(obs_dim));
    let log_std_at = pi.len() - ACT_DIM;
    pi[log_std_at..].copy_from_slice(&[-1.2, -0.7, -1.6, -0.3]);
    let v = normal(crate::nn::value_num_params(obs_dim));
    (
        Policy::from_params(head, obs_dim, pi).expect("policy length"),
        Value::from_params(obs_dim, v).expect("value length"),
    )
}

/// A minibatch of `batch` samples in which about half the ratios lie inside
/// `[1 − ε, 1 + ε]` and half outside, and likewise for the new values
/// against `b_values ± ε`, every one at least 0.02 in log space away from a
/// kink so that a finite-difference step never crosses one.
fn random_batch(policy: &mut Policy<f64>, value: &mut Value<f64>, batch: usize, rng: &mut Rng) -> Batch<f64> {
    let obs: Vec<f64> = (0..batch * policy.obs_dim()).map(|_| f64::sample_standard_normal(rng)).collect();
    let mut actions = vec![0.0; batch * ACT_DIM];
    let mut logprobs = vec![0.0; batch];
    policy.sample(&obs, rng, &mut actions, &mut logprobs);
    let mut newvalue = vec![0.0; batch];
    value.forward(&obs, &mut newvalue);
    // ratio = exp(newlogprob − b_logprobs) = exp(−offset).
    let logprobs = logprobs.iter().enumerate().map(|(k, lp)| lp + offset(rng, k)).collect();
    // newvalue − b_values = offset; draw the inside/outside pattern independently.
    let flip: Vec<usize> = (0..batch).map(|_| rng.random_range(0..2)).collect();
    let values = newvalue.iter().zip(&flip).map(|(v, &f)| v - offset(rng, f)).collect();
    let advantages = (0..batch).map(|_| 0.3 + f64::sample_standard_normal(rng)).collect();
    let returns = newvalue.iter().map(|v| v + f64::sample_standard_normal(rng)).collect();
    Batch { obs, actions, logprobs, advantages, returns, values }
}

/// An offset of magnitude in [0.02, 0.15] (inside ε = 0.2) for even `k`,
/// in [0.3, 0.8] (outside) for odd `k`, of random sign.
fn offset(rng: &mut Rng, k: usize) -> f64 {
    let magnitude = if k.is_multiple_of(2) { rng.random_range(0.02..0.15) } else { rng.random_range(0.3..0.8) };
    if rng.random_bool(0.5) { magnitude } else { -magnitude }
}

fn loss_only(policy: &mut Policy<f64>, value: &mut Value<f64>, batch: &Batch<f64>, coefs: &PpoCoefs) -> f64 {
    let mut ppo = PpoLoss::new();
    let mut gp = vec![0.0; policy.params().len()];
    let mut gv = vec![0.0; value.params().len()];
    ppo.compute(policy, value, &batch.view(), coefs, &mut gp, &mut gv).loss
}

/// Central differences of the loss with respect to every policy parameter
/// (`log_std` included) and every value parameter, compared with the
/// analytic gradient.
fn check_gradient_by_finite_differences(head: Head, clip_vloss: bool, seed: u64) {
    check_gradient_by_finite_differences_at(head, clip_vloss, BASE_OBS_DIM, seed);
}

/// [`check_gradient_by_finite_differences`] for networks of `obs_dim`
/// inputs, on every kernel path this CPU has.
fn check_gradient_by_finite_differences_at(head: Head, clip_vloss: bool, obs_dim: usize, seed: u64) {
    for kernel in Kernel::available() {
        check_gradient_by_finite_differences_on(kernel, head, clip_vloss, obs_dim, seed);
    }
}

/// [`check_gradient_by_finite_differences_at`] on one kernel path.
fn check_gradient_by_finite_differences_on(kernel: Kernel, head: Head, clip_vloss: bool, obs_dim: usize, seed: u64) {
    let mut rng = seed::rng(seed, &[]);
    let (mut policy, mut value) = random_nets(head, obs_dim, &mut rng);
    policy.set_kernel(kernel);
    value.set_kernel(kernel);
    let batch = random_batch(&mut policy, &mut value, 24, &mut rng);
    let coefs = PpoCoefs { clip_vloss, ..COEFS };

    let mut ppo = PpoLoss::new();
    let mut grad_pi = vec![0.0; policy.params().len()];
    let mut grad_v = vec![0.0; value.params().len()];
    let stats = ppo.compute(&mut policy, &mut value, &batch.view(), &coefs, &mut grad_pi, &mut grad_v);
    // Both sides of the clip are present, so both gradient branches are checked.
    assert!(stats.clipfrac > 0.2 && stats.clipfrac < 0.8, "clipfrac {}", stats.clipfrac);

    // With h = 1e-5 the difference quotient's rounding (~ε·|L|/h) and
    // truncation (~h²·L'''/6) errors are both ~1e-11, far below the tolerance;
    // the largest relative error seen over all four configurations is 5e-6.
    let h = 1e-5;
    let mut max_rel = 0.0f64;
    let mut nonzero = 0;
    let mut check = |k: usize, fd: f64, analytic: f64, what: &str| {
        let err = (fd - analytic).abs();
        assert!(
            err <= 1e-6 * (fd.abs() + analytic.abs()) + 1e-9,
            "{kernel}: {what} param {k}: fd {fd:e}, analytic {analytic:e}"
        );
        if analytic.abs() > 1e-6 {
            max_rel = max_rel.max(err / analytic.abs());
            nonzero += 1;
        }
    };
    for k in 0..policy.params().len() {
        let p0 = policy.params()[k];
        policy.params_mut()[k] = p0 + h;
        let up = loss_only(&mut policy, &mut value, &batch, &coefs);
        policy.params_mut()[k] = p0 - h;
        let down = loss_only(&mut policy, &mut value, &batch, &coefs);
        policy.params_mut()[k] = p0;
        check(k, (up - down) / (2.0 * h), grad_pi[k], "policy");
    }
    for k in 0..value.params().len() {
        let p0 = value.params()[k];
        value.params_mut()[k] = p0 + h;
        let up = loss_only(&mut policy, &mut value, &batch, &coefs);
        value.params_mut()[k] = p0 - h;
        let down = loss_only(&mut policy, &mut value, &batch, &coefs);
        value.params_mut()[k] = p0;
        check(k, (up - down) / (2.0 * h), grad_v[k], "value");
    }
    assert!(max_rel < 1e-5, "max relative error {max_rel:e}");
    // Nearly every parameter carries gradient, so the check is not vacuous.
    assert!(nonzero > 9 * (grad_pi.len() + grad_v.len()) / 10, "only {nonzero} non-zero gradients");
    assert!(grad_pi[policy.log_std_range()].iter().all(|g| g.abs() > 1e-4));
}

#[test]
fn gradient_matches_finite_differences_with_extended_observation() {
    // Error integral + previous action + one history frame: 7 + 3 + 4 + 7.
    check_gradient_by_finite_differences_at(Head::Sigmoid, true, 21, 17);
}

#[test]
fn gradient_matches_finite_differences_sigmoid_head_clipped_value_loss() {
    check_gradient_by_finite_differences(Head::Sigmoid, true, 11);
}

#[test]
fn gradient_matches_finite_differences_sigmoid_head_plain_value_loss() {
    check_gradient_by_finite_differences(Head::Sigmoid, false, 12);
}

#[test]
fn gradient_matches_finite_differences_linear_head_clipped_value_loss() {
    check_gradient_by_finite_differences(Head::Linear, true, 13);
}

#[test]
fn gradient_matches_finite_differences_linear_head_plain_value_loss() {
    check_gradient_by_finite_differences(Head::Linear, false, 14);
}

/// CleanRL's minibatch block restated with plain loops over the public
/// `log_prob` and `forward` outputs.
fn reference_stats(policy: &mut Policy<f64>, value: &mut Value<f64>, b: &Batch<f64>, c: &PpoCoefs) -> PpoLossStats {
    let n = b.logprobs.len();
    let nf = n as f64;
    let mut newlogprob = vec![0.0; n];
    policy.log_prob(&b.obs, &b.actions, &mut newlogprob);
    let mut newvalue = vec![0.0; n];
    value.forward(&b.obs, &mut newvalue);
    let entropy = policy.entropy();

    let logratio: Vec<f64> = newlogprob.iter().zip(&b.logprobs).map(|(a, b)| a - b).collect();
    let ratio: Vec<f64> = logratio.iter().map(|x| x.exp()).collect();
    let old_approx_kl = logratio.iter().map(|x| -x).sum::<f64>() / nf;
    let approx_kl = ratio.iter().zip(&logratio).map(|(r, l)| (r - 1.0) - l).sum::<f64>() / nf;
    let clipfrac = ratio.iter().filter(|r| (*r - 1.0).abs() > c.clip_coef).count() as f64 / nf;

    let mut adv = b.advantages.clone();
    if c.norm_adv {
        let mean = adv.iter().sum::<f64>() / nf;
        let std = (adv.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (nf - 1.0)).sqrt();
        adv.iter_mut().for_each(|a| *a = (*a - mean) / (std + 1e-8));
    }
    let pg_loss = (0..n)
        .map(|i| {
            let l1 = -adv[i] * ratio[i];
            let l2 = -adv[i] * ratio[i].clamp(1.0 - c.clip_coef, 1.0 + c.clip_coef);
            l1.max(l2)
        })
        .sum::<f64>()
        / nf;
    let v_loss = if c.clip_vloss {
        let m = (0..n)
            .map(|i| {
                let unclipped = (newvalue[i] - b.returns[i]).powi(2);
                let v_clipped = b.values[i] + (newvalue[i] - b.values[i]).clamp(-c.clip_coef, c.clip_coef);
                unclipped.max((v_clipped - b.returns[i]).powi(2))
            })
            .sum::<f64>();
        0.5 * m / nf
    } else {
        0.5 * (0..n).map(|i| (newvalue[i] - b.returns[i]).powi(2)).sum::<f64>() / nf
    };
    PpoLossStats {
        loss: pg_loss - c.ent_coef * entropy + c.vf_coef * v_loss,
        pg_loss,
        v_loss,
        entropy_loss: entropy,
        approx_kl,
        old_approx_kl,
        clipfrac,
    }
}

#[test]
fn loss_components_match_cleanrl_formulas() {
    let mut rng = seed::rng(21, &[]);
    for head in [Head::Sigmoid, Head::Linear] {
        let (mut policy, mut value) = random_nets(head, OBS_DIM, &mut rng);
        let batch = random_batch(&mut policy, &mut value, 40, &mut rng);
        for norm_adv in [false, true] {
            for clip_vloss in [false, true] {
                let coefs = PpoCoefs { norm_adv, clip_vloss, ..COEFS };
                let want = reference_stats(&mut policy, &mut value, &batch, &coefs);
                let mut gp = vec![0.0; policy.params().len()];
                let mut gv = vec![0.0; value.params().len()];
                let got = PpoLoss::new().compute(&mut policy, &mut value, &batch.view(), &coefs, &mut gp, &mut gv);
                let pairs = [
                    ("loss", got.loss, want.loss),
                    ("pg_loss", got.pg_loss, want.pg_loss),
                    ("v_loss", got.v_loss, want.v_loss),
                    ("entropy_loss", got.entropy_loss, want.entropy_loss),
                    ("approx_kl", got.approx_kl, want.approx_kl),
                    ("old_approx_kl", got.old_approx_kl, want.old_approx_kl),
                    ("clipfrac", got.clipfrac, want.clipfrac),
                ];
                for (name, g, w) in pairs {
                    assert!((g - w).abs() < 1e-12 * (1.0 + w.abs()), "{head:?} {coefs:?} {name}: {g} vs {w}");
                }
                assert!(got.approx_kl > 0.0 && got.clipfrac > 0.0);
            }
        }
    }
}

#[test]
fn fresh_samples_have_unit_ratio_and_the_gradient_step_lowers_the_loss() {
    let mut rng = seed::rng(22, &[]);
    let mut policy = Policy::<f32>::new(Head::Sigmoid, OBS_DIM, -1.6, &mut rng);
    let mut value = Value::<f32>::new(OBS_DIM, &mut rng);
    let n = 64;
    let obs: Vec<f32> = (0..n * OBS_DIM).map(|_| f32::sample_standard_normal(&mut rng)).collect();
    let (mut actions, mut logprobs) = (vec![0.0; n * ACT_DIM], vec![0.0; n]);
    policy.sample(&obs, &mut rng, &mut actions, &mut logprobs);
    let mut values = vec![0.0; n];
    value.forward(&obs, &mut values);
    let advantages: Vec<f32> = (0..n).map(|_| f32::sample_standard_normal(&mut rng)).collect();
    let returns: Vec<f32> = values.iter().zip(&advantages).map(|(v, a)| v + a).collect();
    let batch = Batch { obs, actions, logprobs, advantages, returns, values };

    let mut ppo = PpoLoss::new();
    let mut gp = vec![0.0; policy.params().len()];
    let mut gv = vec![0.0; value.params().len()];
    let before = ppo.compute(&mut policy, &mut value, &batch.view(), &COEFS, &mut gp, &mut gv);
    // The rollout policy is the current one: ratio 1 up to f32 rounding.
    assert!(before.approx_kl.abs() < 1e-10 && before.old_approx_kl.abs() < 1e-5, "{before:?}");
    assert_eq!(before.clipfrac, 0.0);
    // A small step against the gradient lowers the loss.
    for (p, g) in policy.params_mut().iter_mut().zip(&gp) {
        *p -= 1e-3 * g;
    }
    for (p, g) in value.params_mut().iter_mut().zip(&gv) {
        *p -= 1e-3 * g;
    }
    let after = ppo.compute(&mut policy, &mut value, &batch.view(), &COEFS, &mut gp, &mut gv);
    assert!(after.loss < before.loss, "{} !< {}", after.loss, before.loss);
}

#[test]
fn f32_and_f64_paths_agree() {
    let mut rng = seed::rng(23, &[]);
    let (mut policy64, mut value64) = random_nets(Head::Sigmoid, OBS_DIM, &mut rng);
    let batch64 = random_batch(&mut policy64, &mut value64, 32, &mut rng);
    let cast = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let mut policy32 = Policy::from_params(Head::Sigmoid, OBS_DIM, cast(policy64.params())).expect("policy length");
    let mut value32 = Value::from_params(OBS_DIM, cast(value64.params())).expect("value length");
    let batch32: Batch<f32> = batch64.cast();

    let (mut gp64, mut gv64) = (vec![0.0; policy64.params().len()], vec![0.0; value64.params().len()]);
    let (mut gp32, mut gv32) = (vec![0.0f32; gp64.len()], vec![0.0f32; gv64.len()]);
    let s64 = PpoLoss::new().compute(&mut policy64, &mut value64, &batch64.view(), &COEFS, &mut gp64, &mut gv64);
    let s32 = PpoLoss::new().compute(&mut policy32, &mut value32, &batch32.view(), &COEFS, &mut gp32, &mut gv32);
    assert!((s64.loss - s32.loss).abs() < 1e-4 * (1.0 + s64.loss.abs()));
    let scale = gp64.iter().chain(&gv64).fold(0.0f64, |m, g| m.max(g.abs()));
    for (g32, g64) in gp32.iter().chain(&gv32).zip(gp64.iter().chain(&gv64)) {
        assert!((f64::from(*g32) - g64).abs() < 1e-4 * scale, "{g32} vs {g64}");
    }
}

#[test]
fn single_sample_minibatch_with_norm_adv_stays_finite() {
    let mut rng = seed::rng(24, &[]);
    let (mut policy, mut value) = random_nets(Head::Linear, OBS_DIM, &mut rng);
    let batch = random_batch(&mut policy, &mut value, 1, &mut rng);
    let mut gp = vec![0.0; policy.params().len()];
    let mut gv = vec![0.0; value.params().len()];
    let stats = PpoLoss::new().compute(&mut policy, &mut value, &batch.view(), &COEFS, &mut gp, &mut gv);
    assert_eq!(stats.pg_loss, 0.0);
    assert!(stats.loss.is_finite() && gp.iter().chain(&gv).all(|g| g.is_finite()));
}

#[test]
fn grad_norm_clip_rescales_above_and_leaves_below() {
    let mut a = [3.0f32, 0.0];
    let mut b = [0.0f32, 4.0, 12.0];
    let norm = clip_grad_norm(&mut [&mut a[..], &mut b[..]], 0.5);
    assert_eq!(norm, 13.0);
    let after = a.iter().chain(&b).map(|&g| f64::from(g).powi(2)).sum::<f64>().sqrt();
    assert!((after - 0.5).abs() < 1e-6, "norm after clipping {after}");
    // The direction is kept.
    assert!((f64::from(b[2]) / f64::from(a[0]) - 4.0).abs() < 1e-6);

    let mut c = [0.1f32, -0.2];
    let mut d = [0.05f32];
    let (c0, d0) = (c, d);
    let norm = clip_grad_norm(&mut [&mut c[..], &mut d[..]], 0.5);
    assert!((norm - (0.01f64 + 0.04 + 0.0025).sqrt()).abs() < 1e-7);
    assert_eq!((c, d), (c0, d0));
}

#[test]
fn grad_norm_sums_in_the_documented_order() {
    // Slices whose lengths are not multiples of the lanes, as the policy's
    // 1448 and the value net's 1345 are not both.
    let mut rng = seed::rng(21, &[]);
    let mut a: Vec<f32> = (0..1445).map(|_| f32::sample_standard_normal(&mut rng)).collect();
    let mut b: Vec<f32> = (0..1347).map(|_| f32::sample_standard_normal(&mut rng)).collect();
    // Value i of a slice goes to sum i mod NORM_LANES, then pairwise; the
    // slices' sums are added in order.
    let reference = |g: &[f32]| {
        let mut acc = [0.0f64; NORM_LANES];
        for (i, &g) in g.iter().enumerate() {
            acc[i % NORM_LANES] += f64::from(g) * f64::from(g);
        }
        let mut width = NORM_LANES;
        while width > 1 {
            width /= 2;
            for i in 0..width {
                acc[i] += acc[i + width];
            }
        }
        acc[0]
    };
    let (sa, sb) = (reference(&a), reference(&b));
    assert_eq!(grad_sum_of_squares(&a), sa);
    assert_eq!(grad_sum_of_squares(&b), sb);
    let naive = a.iter().chain(&b).map(|&g| f64::from(g) * f64::from(g)).sum::<f64>().sqrt();
    let norm = clip_grad_norm(&mut [&mut a[..], &mut b[..]], 1e9);
    assert_eq!(norm, (0.0 + sa + sb).sqrt());
    assert!((norm - naive).abs() < 1e-12 * naive);
}

#[test]
fn the_clip_taken_one_slice_at_a_time_equals_the_joint_one_bitwise() {
    let mut rng = seed::rng(22, &[]);
    let a: Vec<f32> = (0..1448).map(|_| f32::sample_standard_normal(&mut rng)).collect();
    let b: Vec<f32> = (0..1345).map(|_| f32::sample_standard_normal(&mut rng)).collect();
    let (mut ja, mut jb) = (a.clone(), b.clone());
    let joint = clip_grad_norm(&mut [&mut ja[..], &mut jb[..]], 0.5);
    // As two threads do it: each its own sum, one shared norm, each its own
    // scale.
    let norm = (grad_sum_of_squares(&a) + grad_sum_of_squares(&b)).sqrt();
    let (mut sa, mut sb) = (a, b);
    scale_gradients(&mut sa, norm, 0.5);
    scale_gradients(&mut sb, norm, 0.5);
    assert_eq!(norm.to_bits(), joint.to_bits());
    assert!(sa.iter().zip(&ja).chain(sb.iter().zip(&jb)).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(joint > 0.5, "the clip scaled nothing ({joint})");
}

/// A recurrent policy's minibatch of `seqs` sequences of `steps` steps,
/// time-major, its actions sampled by stepping each sequence one step at
/// a time from its initial state (the actor's loop), with the state zeroed
/// where an episode ended.
struct SeqBatch {
    batch: Batch<f64>,
    h0: Vec<f64>,
    resets: Vec<bool>,
}

impl SeqBatch {
    fn view(&self) -> Minibatch<'_, f64> {
        Minibatch { seq: Some(Sequences { h0: &self.h0, resets: &self.resets }), ..self.batch.view() }
    }
}

fn random_recurrent_policy(obs_dim: usize, hidden: usize, rng: &mut Rng) -> Policy<f64> {
    let n = crate::nn::recurrent_policy_num_params(obs_dim, hidden);
    let mut pi: Vec<f64> = (0..n).map(|_| 0.4 * f64::sample_standard_normal(rng)).collect();
    pi[n - ACT_DIM..].copy_from_slice(&[-1.2, -0.7, -1.6, -0.3]);
    Policy::from_params_gru(Head::Sigmoid, obs_dim, hidden, pi).expect("recurrent policy length")
}

fn random_seq_batch(
    policy: &mut Policy<f64>,
    value: &mut Value<f64>,
    seqs: usize,
    steps: usize,
    rng: &mut Rng,
) -> SeqBatch {
    let (dim, h) = (policy.obs_dim(), policy.state_dim());
    let b = seqs * steps;
    let obs: Vec<f64> = (0..b * dim).map(|_| f64::sample_standard_normal(rng)).collect();
    let h0: Vec<f64> = (0..seqs * h).map(|_| 0.5 * f64::sample_standard_normal(rng)).collect();
    let resets: Vec<bool> = (0..b).map(|i| i >= seqs && i % 5 == 3).collect();
    let (mut actions, mut logprobs) = (vec![0.0; b * ACT_DIM], vec![0.0; b]);
    let mut state = h0.clone();
    for t in 0..steps {
        for s in 0..seqs {
            if resets[t * seqs + s] {
                state[s * h..(s + 1) * h].fill(0.0);
            }
        }
        let rows = t * seqs..(t + 1) * seqs;
        policy.sample_step(
            &obs[rows.start * dim..rows.end * dim],
            &mut state,
            rng,
            &mut actions[rows.start * ACT_DIM..rows.end * ACT_DIM],
            &mut logprobs[rows.clone()],
        );
    }
    // The sequence pass over the minibatch gives the log-probabilities the
    // step-by-step loop sampled with.
    let mut again = vec![0.0; b];
    policy.log_prob_seq(&obs, &h0, &resets, &actions, &mut again);
    for (k, (a, b)) in logprobs.iter().zip(&again).enumerate() {
        assert!((a - b).abs() < 1e-12, "sample {k}: stepped {a} vs sequence {b}");
    }
    let mut newvalue = vec![0.0; b];
    value.forward(&obs, &mut newvalue);
    let logprobs = logprobs.iter().enumerate().map(|(k, lp)| lp + offset(rng, k)).collect();
    let flip: Vec<usize> = (0..b).map(|_| rng.random_range(0..2)).collect();
    let values = newvalue.iter().zip(&flip).map(|(v, &f)| v - offset(rng, f)).collect();
    let advantages = (0..b).map(|_| 0.3 + f64::sample_standard_normal(rng)).collect();
    let returns = newvalue.iter().map(|v| v + f64::sample_standard_normal(rng)).collect();
    SeqBatch { batch: Batch { obs, actions, logprobs, advantages, returns, values }, h0, resets }
}

#[test]
fn recurrent_gradient_is_that_of_the_unrolled_truncated_loss() {
    // The loss of a minibatch of sequences unrolls each sequence from its
    // stored initial state; its gradient (backpropagation through time,
    // truncated at the initial states and cut at the resets) is checked
    // entry by entry against central differences of that loss.
    for kernel in Kernel::available() {
        let mut rng = seed::rng(31, &[]);
        let (obs_dim, hidden, seqs, steps) = (OBS_DIM, 6, 3, 5);
        let mut policy = random_recurrent_policy(obs_dim, hidden, &mut rng);
        let (_, mut value) = random_nets(Head::Sigmoid, obs_dim, &mut rng);
        policy.set_kernel(kernel);
        value.set_kernel(kernel);
        let sb = random_seq_batch(&mut policy, &mut value, seqs, steps, &mut rng);
        let mut ppo = PpoLoss::new();
        let mut grad_pi = vec![0.0; policy.params().len()];
        let stats = ppo.policy_part(&mut policy, &sb.view(), &COEFS, &mut grad_pi);
        assert!(stats.clipfrac > 0.1 && stats.clipfrac < 0.9, "clipfrac {}", stats.clipfrac);
        let loss = |policy: &mut Policy<f64>| {
            let mut g = vec![0.0; policy.params().len()];
            PpoLoss::new().policy_part(policy, &sb.view(), &COEFS, &mut g).loss
        };
        let h = 1e-5;
        let mut nonzero = 0;
        for k in 0..policy.params().len() {
            let p0 = policy.params()[k];
            policy.params_mut()[k] = p0 + h;
            let up = loss(&mut policy);
            policy.params_mut()[k] = p0 - h;
            let down = loss(&mut policy);
            policy.params_mut()[k] = p0;
            let fd = (up - down) / (2.0 * h);
            let err = (fd - grad_pi[k]).abs();
            assert!(
                err <= 1e-6 * (fd.abs() + grad_pi[k].abs()) + 1e-9,
                "{kernel}: param {k}: fd {fd:e}, bptt {:e}",
                grad_pi[k]
            );
            nonzero += usize::from(grad_pi[k].abs() > 1e-6);
        }
        // The GRU's weights carry gradient, through time too.
        let gru = policy.gru_range();
        let gru_nonzero = grad_pi[gru.clone()].iter().filter(|g| g.abs() > 1e-6).count();
        assert!(gru_nonzero > 9 * gru.len() / 10, "{gru_nonzero} of {}", gru.len());
        assert!(nonzero > 9 * grad_pi.len() / 10, "only {nonzero} non-zero gradients");
    }
}

#[test]
fn the_truncated_gradient_equals_a_reference_loop_over_sequences() {
    // A minibatch of sequences gives the sum of its sequences' gradients
    // taken one sequence at a time (with the advantage normalisation off,
    // which couples the samples, and each sequence's share of the mean).
    let mut rng = seed::rng(32, &[]);
    let (hidden, seqs, steps) = (5, 4, 6);
    let mut policy = random_recurrent_policy(OBS_DIM, hidden, &mut rng);
    let (_, mut value) = random_nets(Head::Sigmoid, OBS_DIM, &mut rng);
    let sb = random_seq_batch(&mut policy, &mut value, seqs, steps, &mut rng);
    let coefs = PpoCoefs { norm_adv: false, ent_coef: 0.0, ..COEFS };
    let mut whole = vec![0.0; policy.params().len()];
    PpoLoss::new().policy_part(&mut policy, &sb.view(), &coefs, &mut whole);
    let mut summed = vec![0.0; policy.params().len()];
    let (dim, h) = (OBS_DIM, hidden);
    for s in 0..seqs {
        let pick = |v: &[f64], w: usize| -> Vec<f64> {
            (0..steps).flat_map(|t| v[(t * seqs + s) * w..(t * seqs + s + 1) * w].to_vec()).collect()
        };
        let one = Batch {
            obs: pick(&sb.batch.obs, dim),
            actions: pick(&sb.batch.actions, ACT_DIM),
            logprobs: pick(&sb.batch.logprobs, 1),
            advantages: pick(&sb.batch.advantages, 1),
            returns: pick(&sb.batch.returns, 1),
            values: pick(&sb.batch.values, 1),
        };
        let resets: Vec<bool> = (0..steps).map(|t| sb.resets[t * seqs + s]).collect();
        let h0 = sb.h0[s * h..(s + 1) * h].to_vec();
        let mb = Minibatch { seq: Some(Sequences { h0: &h0, resets: &resets }), ..one.view() };
        let mut g = vec![0.0; policy.params().len()];
        PpoLoss::new().policy_part(&mut policy, &mb, &coefs, &mut g);
        // Each sequence's loss is a mean over its steps, the whole one over
        // all of them.
        for (acc, g) in summed.iter_mut().zip(&g) {
            *acc += g / seqs as f64;
        }
    }
    for (k, (a, b)) in whole.iter().zip(&summed).enumerate() {
        assert!((a - b).abs() <= 1e-12 * (1.0 + a.abs()), "param {k}: {a} vs {b}");
    }
}
