//! CAPS smoothness regularisation of the policy (Mysore et al., "Regularizing
//! Action Policies for Smooth Control with Reinforcement Learning", ICRA
//! 2021, eq. 4–6), added to the PPO loss.
//!
//! With `μ(s)` the policy's mean action (after the head, in duty units):
//!
//! * the **temporal** term `L_T = (1/P) Σ_p ‖μ(s_t) − μ(s_{t+1})‖₂` over the
//!   `P` samples of the minibatch whose next state is one the policy acted
//!   in (the same episode), which charges a change of command from one
//!   step to the next;
//! * the **spatial** term `L_S = (1/B) Σ_b ‖μ(s_b) − μ(s̃_b)‖₂` with
//!   `s̃_b ~ N(s_b, σ²)` drawn per sample, which charges a policy whose
//!   command jumps between nearby states.
//!
//! The loss is `λ_T·L_T + λ_S·L_S` (`ppo.caps_temporal_weight`,
//! `ppo.caps_spatial_weight`); both terms depend on the mean only, so they
//! reach the MLP's parameters and not `log_std`. The gradient of the
//! Euclidean norm is `d/‖d‖`, and 0 where `d = 0`, which is the subgradient
//! PyTorch's `torch.norm` gives there. Gradients flow into both ends of each
//! pair, as in the paper: the regulariser pulls `μ(s_{t+1})` towards `μ(s_t)`
//! as much as the other way round.

use super::policy::Policy;
use super::real::Real;
use crate::env::ACT_DIM;

/// The two weights of the regulariser; a zero weight turns its term off.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CapsCoefs {
    /// `λ_T`, weight of the temporal term.
    pub temporal_weight: f64,
    /// `λ_S`, weight of the spatial term.
    pub spatial_weight: f64,
}

impl CapsCoefs {
    /// Whether either term is on.
    pub fn is_on(&self) -> bool {
        self.temporal_weight > 0.0 || self.spatial_weight > 0.0
    }
}

/// The states of one minibatch that the regulariser compares, `B` samples
/// of `obs_dim` values each, sample-major as every batch.
#[derive(Clone, Copy, Debug)]
pub struct CapsBatch<'a, T = f32> {
    /// The minibatch's observations `s_b`, `B × obs_dim`.
    pub b_obs: &'a [T],
    /// The next observation of each sample `s_{t+1}`, `B × obs_dim`; empty
    /// when the temporal term is off. Rows whose `b_next_valid` is 0 are
    /// ignored.
    pub b_next_obs: &'a [T],
    /// 1 where `b_next_obs` holds a state of the same episode, 0 where the
    /// episode ended at this step (the next state is a reset); `B` values,
    /// empty when the temporal term is off.
    pub b_next_valid: &'a [T],
    /// The perturbed observations `s̃_b`, `B × obs_dim`; empty when the
    /// spatial term is off.
    pub b_noisy_obs: &'a [T],
}

/// The regulariser's terms on one minibatch, unweighted.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CapsStats {
    /// `L_T`: mean distance between consecutive mean actions (0 when off or
    /// when no pair is valid).
    pub temporal: f64,
    /// `L_S`: mean distance between the mean actions of a state and its
    /// perturbation (0 when off).
    pub spatial: f64,
}

impl CapsStats {
    /// `λ_T·L_T + λ_S·L_S`, what the loss adds.
    pub fn weighted(&self, coefs: &CapsCoefs) -> f64 {
        coefs.temporal_weight * self.temporal + coefs.spatial_weight * self.spatial
    }
}

/// Scratch space of the regulariser, kept between calls so that a warmed-up
/// loss makes no allocation.
#[derive(Clone, Debug, Default)]
pub struct CapsLoss<T = f32> {
    /// `[s; s_{t+1}; s̃]`, the rows of one forward pass.
    input: Vec<T>,
    /// dL/d(MLP output) for those rows.
    d_z: Vec<T>,
}

impl<T: Real> CapsLoss<T> {
    /// Empty scratch space; the first call sizes it.
    pub fn new() -> Self {
        CapsLoss { input: Vec::new(), d_z: Vec::new() }
    }

    /// Evaluates the regulariser of `policy` on `batch` and **adds** the
    /// gradient of `λ_T·L_T + λ_S·L_S` with respect to the policy's flat
    /// parameters into `grad_policy` (the `log_std` entries get nothing).
    /// Returns the unweighted terms. Does nothing when both weights are 0.
    ///
    /// The policy's activation cache is overwritten: call this after the
    /// PPO loss's backward pass, not between its forward and backward.
    ///
    /// # Panics
    /// If a slice that an active term needs does not describe `B ≥ 1`
    /// samples, or `grad_policy` has the wrong length.
    pub fn add_gradient(
        &mut self,
        policy: &mut Policy<T>,
        batch: &CapsBatch<'_, T>,
        coefs: &CapsCoefs,
        grad_policy: &mut [T],
    ) -> CapsStats {
        if !coefs.is_on() {
            return CapsStats::default();
        }
        let dim = policy.obs_dim();
        let rows = batch.b_obs.len() / dim;
        assert!(rows > 0 && batch.b_obs.len() == rows * dim, "b_obs length");
        assert_eq!(grad_policy.len(), policy.params.len(), "grad_policy length");
        let temporal = coefs.temporal_weight > 0.0;
        let spatial = coefs.spatial_weight > 0.0;
        if temporal {
            assert_eq!(batch.b_next_obs.len(), rows * dim, "b_next_obs length");
            assert_eq!(batch.b_next_valid.len(), rows, "b_next_valid length");
        }
        if spatial {
            assert_eq!(batch.b_noisy_obs.len(), rows * dim, "b_noisy_obs length");
        }

        // One forward pass over [s; s_{t+1}; s̃]: block 0 is s, then the
        // active terms' blocks in that order.
        self.input.clear();
        self.input.extend_from_slice(batch.b_obs);
        let next_block = temporal.then(|| {
            self.input.extend_from_slice(batch.b_next_obs);
            1
        });
        let noisy_block = spatial.then(|| {
            self.input.extend_from_slice(batch.b_noisy_obs);
            1 + usize::from(temporal)
        });
        let blocks = 1 + usize::from(temporal) + usize::from(spatial);
        self.d_z.clear();
        self.d_z.resize(blocks * rows * ACT_DIM, T::ZERO);
        let head = policy.head;
        let z = policy.forward_z(&self.input);
        let mean_and_slope = |row: usize| -> ([T; ACT_DIM], [T; ACT_DIM]) {
            let mut mean = [T::ZERO; ACT_DIM];
            let mut slope = [T::ZERO; ACT_DIM];
            for d in 0..ACT_DIM {
                (mean[d], slope[d]) = head.mean_and_slope(z[row * ACT_DIM + d]);
            }
            (mean, slope)
        };

        let mut stats = CapsStats::default();
        // Adds the gradient of `weight · ‖μ(row a) − μ(row b)‖` to d_z and
        // returns the distance.
        let pair = |d_z: &mut [T], a: usize, b: usize, weight: T| -> f64 {
            let ((mean_a, slope_a), (mean_b, slope_b)) = (mean_and_slope(a), mean_and_slope(b));
            let diff: [T; ACT_DIM] = std::array::from_fn(|d| mean_a[d] - mean_b[d]);
            let norm = diff.iter().fold(T::ZERO, |s, &x| s + x * x).sqrt();
            if norm > T::ZERO {
                for d in 0..ACT_DIM {
                    let g = weight * diff[d] / norm;
                    d_z[a * ACT_DIM + d] += g * slope_a[d];
                    d_z[b * ACT_DIM + d] -= g * slope_b[d];
                }
            }
            norm.to_f64()
        };
        if let Some(block) = next_block {
            let pairs = batch.b_next_valid.iter().filter(|&&v| v > T::ZERO).count();
            if pairs > 0 {
                let weight = T::from_f64(coefs.temporal_weight / pairs as f64);
                let mut total = 0.0;
                for r in (0..rows).filter(|&r| batch.b_next_valid[r] > T::ZERO) {
                    total += pair(&mut self.d_z, r, block * rows + r, weight);
                }
                stats.temporal = total / pairs as f64;
            }
        }
        if let Some(block) = noisy_block {
            let weight = T::from_f64(coefs.spatial_weight / rows as f64);
            let mut total = 0.0;
            for r in 0..rows {
                total += pair(&mut self.d_z, r, block * rows + r, weight);
            }
            stats.spatial = total / rows as f64;
        }

        let mlp_len = policy.mlp.num_params();
        policy.mlp.backward(&policy.params[..mlp_len], &mut policy.cache, &self.d_z, &mut grad_policy[..mlp_len]);
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Head;
    use crate::seed::{self, Rng};

    const OBS_DIM: usize = 5;

    /// A policy with every MLP parameter drawn from N(0, 0.5²), so that the
    /// mean actions of different states differ visibly.
    fn random_policy(head: Head, rng: &mut Rng) -> Policy<f64> {
        let n = crate::nn::policy_num_params(OBS_DIM);
        let params = (0..n).map(|_| 0.5 * f64::sample_standard_normal(rng)).collect();
        Policy::from_params(head, OBS_DIM, params).expect("sized for OBS_DIM")
    }

    fn normal(n: usize, rng: &mut Rng) -> Vec<f64> {
        (0..n).map(|_| f64::sample_standard_normal(rng)).collect()
    }

    /// Owned inputs of one call.
    struct Case {
        obs: Vec<f64>,
        next: Vec<f64>,
        valid: Vec<f64>,
        noisy: Vec<f64>,
    }

    impl Case {
        fn new(rows: usize, rng: &mut Rng) -> Case {
            let obs = normal(rows * OBS_DIM, rng);
            let next = normal(rows * OBS_DIM, rng);
            let noisy = obs.iter().map(|x| x + 0.3 * f64::sample_standard_normal(rng)).collect();
            // Sample 1 ends its episode: its next state is not a pair.
            let valid = (0..rows).map(|r| if r == 1 { 0.0 } else { 1.0 }).collect();
            Case { obs, next, valid, noisy }
        }

        fn batch(&self) -> CapsBatch<'_, f64> {
            CapsBatch { b_obs: &self.obs, b_next_obs: &self.next, b_next_valid: &self.valid, b_noisy_obs: &self.noisy }
        }
    }

    fn mean_action(policy: &mut Policy<f64>, obs: &[f64]) -> Vec<f64> {
        let mut a = vec![0.0; obs.len() / OBS_DIM * ACT_DIM];
        policy.act_deterministic(obs, &mut a);
        a
    }

    fn distance(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
    }

    /// The terms restated from their definitions, through the policy's own
    /// deterministic action.
    fn reference(policy: &mut Policy<f64>, case: &Case) -> CapsStats {
        let rows = case.valid.len();
        let (mean, next, noisy) =
            (mean_action(policy, &case.obs), mean_action(policy, &case.next), mean_action(policy, &case.noisy));
        let row = |v: &[f64], r: usize| v[r * ACT_DIM..(r + 1) * ACT_DIM].to_vec();
        let valid: Vec<usize> = (0..rows).filter(|&r| case.valid[r] == 1.0).collect();
        let temporal =
            valid.iter().map(|&r| distance(&row(&mean, r), &row(&next, r))).sum::<f64>() / valid.len() as f64;
        let spatial = (0..rows).map(|r| distance(&row(&mean, r), &row(&noisy, r))).sum::<f64>() / rows as f64;
        CapsStats { temporal, spatial }
    }

    #[test]
    fn the_terms_are_the_mean_distances_of_their_definitions() {
        let mut rng = seed::rng(7, &[1]);
        for head in [Head::Sigmoid, Head::Linear] {
            let mut policy = random_policy(head, &mut rng);
            let case = Case::new(6, &mut rng);
            let want = reference(&mut policy, &case);
            let coefs = CapsCoefs { temporal_weight: 0.7, spatial_weight: 0.2 };
            let mut grad = vec![0.0; policy.params().len()];
            let got = CapsLoss::new().add_gradient(&mut policy, &case.batch(), &coefs, &mut grad);
            assert!((got.temporal - want.temporal).abs() < 1e-12, "{got:?} against {want:?}");
            assert!((got.spatial - want.spatial).abs() < 1e-12, "{got:?} against {want:?}");
            assert!((got.weighted(&coefs) - (0.7 * want.temporal + 0.2 * want.spatial)).abs() < 1e-12);
        }
    }

    #[test]
    fn the_gradient_matches_finite_differences_and_is_added() {
        let mut rng = seed::rng(7, &[2]);
        for head in [Head::Sigmoid, Head::Linear] {
            let mut policy = random_policy(head, &mut rng);
            let case = Case::new(5, &mut rng);
            let coefs = CapsCoefs { temporal_weight: 0.9, spatial_weight: 0.4 };
            // The gradient is added: start from a known offset.
            let offset: Vec<f64> = (0..policy.params().len()).map(|i| i as f64 * 1e-3).collect();
            let mut grad = offset.clone();
            CapsLoss::new().add_gradient(&mut policy, &case.batch(), &coefs, &mut grad);
            let loss = |p: &mut Policy<f64>| reference(p, &case).weighted(&coefs);
            let h = 1e-6;
            let log_std = policy.log_std_range();
            for i in 0..policy.params().len() {
                let base = policy.params()[i];
                policy.params_mut()[i] = base + h;
                let up = loss(&mut policy);
                policy.params_mut()[i] = base - h;
                let down = loss(&mut policy);
                policy.params_mut()[i] = base;
                let numeric = (up - down) / (2.0 * h);
                let analytic = grad[i] - offset[i];
                assert!(
                    (numeric - analytic).abs() < 1e-6 * (1.0 + numeric.abs()),
                    "{head:?} parameter {i}: finite difference {numeric}, gradient {analytic}"
                );
                if log_std.contains(&i) {
                    assert_eq!(analytic, 0.0, "the terms do not depend on log_std");
                }
            }
        }
    }

    #[test]
    fn a_constant_policy_has_zero_terms_and_zero_gradient() {
        // Equal states give equal actions: every distance is 0, where the
        // norm's subgradient is 0.
        let mut rng = seed::rng(7, &[3]);
        let mut policy = random_policy(Head::Sigmoid, &mut rng);
        let obs = normal(4 * OBS_DIM, &mut rng);
        let valid = vec![1.0; 4];
        let batch = CapsBatch { b_obs: &obs, b_next_obs: &obs, b_next_valid: &valid, b_noisy_obs: &obs };
        let coefs = CapsCoefs { temporal_weight: 1.0, spatial_weight: 1.0 };
        let mut grad = vec![0.0; policy.params().len()];
        let stats = CapsLoss::new().add_gradient(&mut policy, &batch, &coefs, &mut grad);
        assert_eq!(stats, CapsStats::default());
        assert!(grad.iter().all(|&g| g == 0.0));
    }

    #[test]
    fn weights_of_zero_leave_the_gradient_and_need_no_inputs() {
        let mut rng = seed::rng(7, &[4]);
        let mut policy = random_policy(Head::Linear, &mut rng);
        let obs = normal(3 * OBS_DIM, &mut rng);
        let batch = CapsBatch { b_obs: &obs, b_next_obs: &[], b_next_valid: &[], b_noisy_obs: &[] };
        let mut grad = vec![0.25; policy.params().len()];
        let stats = CapsLoss::new().add_gradient(&mut policy, &batch, &CapsCoefs::default(), &mut grad);
        assert_eq!(stats, CapsStats::default());
        assert!(grad.iter().all(|&g| g == 0.25));
        // One term alone needs only its own inputs.
        let spatial = CapsCoefs { temporal_weight: 0.0, spatial_weight: 1.0 };
        let noisy: Vec<f64> = obs.iter().map(|x| x + 0.1).collect();
        let batch = CapsBatch { b_noisy_obs: &noisy, ..batch };
        let stats = CapsLoss::new().add_gradient(&mut policy, &batch, &spatial, &mut grad);
        assert_eq!(stats.temporal, 0.0);
        assert!(stats.spatial > 0.0);
    }

    #[test]
    fn a_minibatch_without_a_valid_pair_has_no_temporal_term() {
        let mut rng = seed::rng(7, &[5]);
        let mut policy = random_policy(Head::Sigmoid, &mut rng);
        let obs = normal(2 * OBS_DIM, &mut rng);
        let next = normal(2 * OBS_DIM, &mut rng);
        let valid = vec![0.0; 2];
        let batch = CapsBatch { b_obs: &obs, b_next_obs: &next, b_next_valid: &valid, b_noisy_obs: &[] };
        let coefs = CapsCoefs { temporal_weight: 1.0, spatial_weight: 0.0 };
        let mut grad = vec![0.0; policy.params().len()];
        let stats = CapsLoss::new().add_gradient(&mut policy, &batch, &coefs, &mut grad);
        assert_eq!(stats.temporal, 0.0);
        assert!(grad.iter().all(|&g| g == 0.0));
    }
}
