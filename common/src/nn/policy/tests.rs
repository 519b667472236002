//! Tests of the Gaussian policy: its parameter layout, the heads and their
//! slopes against finite differences, sampling moments and the closed forms
//! of the log-probability and entropy.

use super::*;
use crate::seed;

const OBS_DIM: usize = BASE_OBS_DIM;

fn obs_batch(batch: usize, scale: f32, rng: &mut Rng) -> Vec<f32> {
    (0..batch * OBS_DIM).map(|_| scale * f32::sample_standard_normal(rng)).collect()
}

#[test]
fn parameter_count_and_log_std_placement() {
    let policy = Policy::<f32>::new(Head::Sigmoid, OBS_DIM, -1.6, &mut seed::rng(1, &[]));
    assert_eq!(policy.params().len(), 1448);
    assert_eq!(policy.mlp().num_params(), 1444);
    assert_eq!(policy.log_std_range(), 1444..1448);
    let wider = Policy::<f32>::new(Head::Sigmoid, 14, -1.6, &mut seed::rng(1, &[]));
    assert_eq!(wider.params().len(), policy_num_params(14));
    assert_eq!(wider.params().len(), 1448 + 7 * HIDDEN);
    assert_eq!((wider.obs_dim(), wider.log_std()), (14, &[-1.6f32; 4][..]));
    for dim in [1, 7, 14, MAX_OBS_DIM] {
        assert_eq!(obs_dim_of_policy(policy_num_params(dim)), Some(dim));
    }
    for n in [0, 10, policy_num_params(7) + 1, policy_num_params(MAX_OBS_DIM + 1), policy_num_params(0)] {
        assert_eq!(obs_dim_of_policy(n), None, "{n}");
    }
    assert_eq!(policy.log_std(), &[-1.6f32; 4]);
    assert_eq!(policy.entropy(), gaussian_entropy(&[-1.6f32; 4]));
}

#[test]
fn initial_mean_sets_the_output_bias_through_the_head() {
    let mut rng = seed::rng(9, &[]);
    for head in [Head::Sigmoid, Head::Linear] {
        let mut policy = Policy::<f64>::new(head, OBS_DIM, -1.6, &mut rng);
        policy.set_initial_mean(0.4);
        // Zero observations meet zero hidden biases: the output is the bias alone.
        let mut mean = vec![0.0; ACT_DIM];
        policy.act_deterministic(&[0.0; OBS_DIM], &mut mean);
        assert!(mean.iter().all(|m| (m - 0.4).abs() < 1e-12), "{head:?}: {mean:?}");
        let (_, bias) = policy.mlp().layer_ranges(2);
        let z = policy.params()[bias][0];
        assert!((head.mean_and_slope(z).0 - 0.4).abs() < 1e-12);
    }
}

#[test]
fn sigmoid_mean_stays_strictly_inside_unit_interval() {
    for z in [-1e30f32, -1e4, -100.0, -20.0, -15.0, 0.0, 15.0, 20.0, 100.0, 1e4, 1e30, f32::MAX, f32::MIN] {
        let (m, _) = Head::Sigmoid.mean_and_slope(z);
        assert!(m > 0.0 && m < 1.0, "sigmoid({z}) = {m}");
    }
    // Blow up the output layer so the pre-activations are huge.
    let mut rng = seed::rng(2, &[]);
    let mut policy = Policy::<f32>::new(Head::Sigmoid, OBS_DIM, -1.6, &mut rng);
    let (weights, _) = policy.mlp().layer_ranges(2);
    for w in &mut policy.params_mut()[weights] {
        *w *= 1e6;
    }
    let obs = obs_batch(64, 10.0, &mut rng);
    let mut mean = vec![0.0; 64 * ACT_DIM];
    policy.act_deterministic(&obs, &mut mean);
    assert!(mean.iter().all(|&m| m > 0.0 && m < 1.0));
    assert!(mean.iter().any(|&m| m < 1e-6) && mean.iter().any(|&m| m > 1.0 - 1e-6), "inputs were not extreme");
}

#[test]
fn head_slopes_match_finite_differences() {
    for head in [Head::Sigmoid, Head::Linear] {
        for z in [-3.0f64, -0.4, 0.0, 0.7, 5.0] {
            let (_, slope) = head.mean_and_slope(z);
            let h = 1e-6;
            let fd = (head.mean_and_slope(z + h).0 - head.mean_and_slope(z - h).0) / (2.0 * h);
            assert!((fd - slope).abs() < 1e-9, "{head:?} at {z}: {fd} vs {slope}");
        }
    }
    assert_eq!(Head::Sigmoid.mean_and_slope(0.0f64), (0.5, 0.25));
    assert_eq!(Head::Linear.mean_and_slope(0.3f64), (0.3, 1.0));
}

#[test]
fn deterministic_action_is_the_mean_of_the_sampled_distribution() {
    let mut rng = seed::rng(3, &[]);
    for head in [Head::Sigmoid, Head::Linear] {
        let mut policy = Policy::<f32>::new(head, OBS_DIM, -1.0, &mut rng);
        let obs = obs_batch(5, 1.0, &mut rng);
        let mut mean = vec![0.0; 5 * ACT_DIM];
        policy.act_deterministic(&obs, &mut mean);
        // The mean is the head applied to the MLP output.
        let z = policy.forward_z(&obs).to_vec();
        for (m, z) in mean.iter().zip(&z) {
            assert_eq!(*m, head.mean_and_slope(*z).0);
        }
        // With a vanishing std, samples collapse onto the deterministic action.
        let mut narrow = Policy::from_params(head, OBS_DIM, policy.params().to_vec()).expect("same length");
        let range = narrow.log_std_range();
        narrow.params_mut()[range].fill(-30.0);
        let (mut actions, mut logprobs) = (vec![0.0; 5 * ACT_DIM], vec![0.0; 5]);
        narrow.sample(&obs, &mut rng, &mut actions, &mut logprobs);
        assert_eq!(actions, mean);
    }
}

#[test]
fn sampling_has_the_right_moments_and_log_probs() {
    let mut rng = seed::rng(4, &[]);
    let mut policy = Policy::<f64>::new(Head::Sigmoid, OBS_DIM, 0.0, &mut rng);
    let log_std = [-1.0, -2.0, 0.5, -0.3];
    let range = policy.log_std_range();
    policy.params_mut()[range].copy_from_slice(&log_std);
    let n = 20_000;
    let obs = vec![0.25; n * OBS_DIM];
    let (mut actions, mut logprobs) = (vec![0.0; n * ACT_DIM], vec![0.0; n]);
    policy.sample(&obs, &mut rng, &mut actions, &mut logprobs);
    let mut mean = vec![0.0; ACT_DIM];
    policy.act_deterministic(&obs[..OBS_DIM], &mut mean);
    for d in 0..ACT_DIM {
        let xs: Vec<f64> = actions.iter().skip(d).step_by(ACT_DIM).copied().collect();
        let m = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
        let sigma = f64::exp(log_std[d]);
        // Four standard errors of the mean and of the std.
        assert!((m - mean[d]).abs() < 4.0 * sigma / (n as f64).sqrt(), "dim {d} mean {m} vs {}", mean[d]);
        assert!((var.sqrt() - sigma).abs() < 4.0 * sigma / (2.0 * n as f64).sqrt(), "dim {d} std");
    }
    // The returned log-probs are those `log_prob` recomputes.
    let mut again = vec![0.0; n];
    policy.log_prob(&obs, &actions, &mut again);
    for (a, b) in logprobs.iter().zip(&again) {
        assert!((a - b).abs() < 1e-12);
    }
}

#[test]
fn log_prob_and_entropy_match_closed_forms() {
    let action = [0.3f64, 0.9, -0.2, 0.5];
    let mean = [0.5f64, 0.4, 0.1, 0.5];
    let log_std = [-1.0f64, 0.2, -0.5, -2.0];
    // Product of the four 1-D densities exp(−(a−μ)²/2σ²)/(σ√(2π)).
    let density: f64 = (0..4)
        .map(|d| {
            let sigma = log_std[d].exp();
            (-(action[d] - mean[d]).powi(2) / (2.0 * sigma * sigma)).exp()
                / (sigma * (2.0 * std::f64::consts::PI).sqrt())
        })
        .product();
    assert!((gaussian_log_prob(&action, &mean, &log_std) - density.ln()).abs() < 1e-12);
    // Entropy of a diagonal Gaussian: ½ ln((2πe)^k det Σ).
    let det: f64 = log_std.iter().map(|s| (2.0 * s).exp()).product();
    let closed = 0.5 * ((2.0 * std::f64::consts::PI * std::f64::consts::E).powi(4) * det).ln();
    assert!((gaussian_entropy(&log_std) - closed).abs() < 1e-12);
    // Policy::log_prob uses the head's mean and the learned log_std.
    let mut policy = Policy::<f64>::new(Head::Linear, OBS_DIM, 0.0, &mut seed::rng(5, &[]));
    let range = policy.log_std_range();
    policy.params_mut()[range].copy_from_slice(&log_std);
    let obs = [0.1, 0.2, -0.3, 0.4, 0.5, 0.6, 0.7];
    let mut m = [0.0; ACT_DIM];
    policy.act_deterministic(&obs, &mut m);
    let mut lp = [0.0];
    policy.log_prob(&obs, &action, &mut lp);
    assert!((lp[0] - gaussian_log_prob(&action, &m, &log_std)).abs() < 1e-12);
    assert!((policy.entropy() - closed).abs() < 1e-12);
}

#[test]
fn wrong_parameter_length_is_an_error() {
    let err = Policy::<f32>::from_params(Head::Sigmoid, OBS_DIM, vec![0.0; 10]).expect_err("too short");
    assert_eq!(err, ShapeError { what: "policy parameters", expected: 1448, got: 10 });
    let mut policy = Policy::<f32>::new(Head::Linear, OBS_DIM, -1.0, &mut seed::rng(6, &[]));
    assert!(policy.set_params(&[0.0; 1449]).is_err());
    assert!(policy.set_params(&vec![0.5; 1448]).is_ok());
    assert_eq!(policy.log_std(), &[0.5; 4]);
}

/// The correlated sampler at ρ = 0 draws what `sample` draws, bit for bit;
/// at ρ = 0.9 one environment's standardised noise `(a − mean)/σ` over
/// many steps has variance 1 and lag-1 autocorrelation ρ (the AR(1)'s
/// closed forms), its log-probabilities are the one-step Gaussian's, and a
/// fresh flag restarts the draw without the past.
#[test]
fn correlated_sampling_is_an_ar1_with_unit_variance() {
    let mut rng = seed::rng(5, &[]);
    let mut policy = Policy::<f32>::new(Head::Linear, OBS_DIM, -1.0, &mut rng);
    let obs = obs_batch(3, 1.0, &mut rng);
    let (mut white, mut lp_white) = (vec![0.0; 3 * ACT_DIM], vec![0.0; 3]);
    let (mut red, mut lp_red) = (vec![0.0; 3 * ACT_DIM], vec![0.0; 3]);
    let (mut noise, mut fresh) = (vec![0.3; 3 * ACT_DIM], vec![false; 3]);
    let (mut r1, mut r2) = (seed::rng(6, &[]), seed::rng(6, &[]));
    policy.sample(&obs, &mut r1, &mut white, &mut lp_white);
    policy.mean_step(&obs, &mut [], &mut red);
    policy.add_correlated_noise(0.0, &mut noise, &mut fresh, &mut r2, &mut red, &mut lp_red);
    assert_eq!((white, lp_white), (red, lp_red));

    let rho = 0.9;
    let steps = 200_000;
    let one = &obs[..OBS_DIM];
    let mut mean = vec![0.0; ACT_DIM];
    policy.act_deterministic(one, &mut mean);
    let sigma: Vec<f32> = policy.log_std().iter().map(|s| s.exp()).collect();
    let (mut noise, mut fresh) = (vec![0.0; ACT_DIM], vec![true]);
    let (mut action, mut lp) = (vec![0.0; ACT_DIM], vec![0.0]);
    let mut n: Vec<Vec<f64>> = (0..ACT_DIM).map(|_| Vec::with_capacity(steps)).collect();
    for _ in 0..steps {
        action.copy_from_slice(&mean);
        policy.add_correlated_noise(rho, &mut noise, &mut fresh, &mut rng, &mut action, &mut lp);
        assert_eq!(lp[0], gaussian_log_prob(&action, &mean, policy.log_std()));
        for d in 0..ACT_DIM {
            n[d].push(f64::from((action[d] - mean[d]) / sigma[d]));
        }
    }
    for (d, xs) in n.iter().enumerate() {
        let var = xs.iter().map(|x| x * x).sum::<f64>() / steps as f64;
        let lag1 = xs.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (steps - 1) as f64;
        // For an AR(1) at 0.9 the standard error of either estimate is
        // about sqrt(2(1 + ρ²)/(1 − ρ²)/steps) = 0.01: 0.05 is five of them.
        assert!((var - 1.0).abs() < 0.05, "motor {d}: variance {var}");
        assert!((lag1 - f64::from(rho)).abs() < 0.05, "motor {d}: lag-1 covariance {lag1}");
    }
    // A fresh start forgets: the same generator state gives the same draw
    // whatever the noise held before.
    let (mut a, mut b) = (vec![5.0; ACT_DIM], vec![-5.0; ACT_DIM]);
    let (mut ra, mut rb) = (seed::rng(7, &[]), seed::rng(7, &[]));
    let (mut x, mut y) = (mean.clone(), mean.clone());
    policy.add_correlated_noise(rho, &mut a, &mut [true], &mut ra, &mut x, &mut lp);
    policy.add_correlated_noise(rho, &mut b, &mut [true], &mut rb, &mut y, &mut lp);
    assert_eq!((x, a), (y, b));
}
