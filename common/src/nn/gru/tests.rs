//! Tests of the GRU layer: its layout, the forward pass against the textbook
//! cell on every kernel path, the backward pass through time against finite
//! differences, resets, and the orthogonal initialisation.

use rand::RngExt;
use rand_distr::StandardNormal;

use super::*;
use crate::seed;

fn random_vec<T: Real>(n: usize, scale: f64, rng: &mut Rng) -> Vec<T> {
    (0..n).map(|_| T::from_f64(scale * rng.sample::<f64, _>(StandardNormal))).collect()
}

/// Resets at a few steps of a few sequences, and never at step 0 of
/// sequence 0, so that both cases are covered.
fn some_resets(steps: usize, seqs: usize) -> Vec<bool> {
    (0..steps * seqs).map(|i| i % 7 == 5).collect()
}

/// The textbook cell, one sequence and one step at a time, in f64,
/// reading the documented layout.
fn naive(gru: &Gru, p: &[f64], input: &[f64], h0: &[f64], resets: &[bool]) -> Vec<f64> {
    let (n_in, h) = (gru.input_dim(), gru.hidden_dim());
    let seqs = h0.len() / h;
    let steps = input.len() / (n_in * seqs);
    let rg = gru.ranges();
    let mut out = vec![0.0; steps * seqs * h];
    for s in 0..seqs {
        let mut state = h0[s * h..(s + 1) * h].to_vec();
        for t in 0..steps {
            if resets[t * seqs + s] {
                state.fill(0.0);
            }
            let x = &input[(t * seqs + s) * n_in..(t * seqs + s + 1) * n_in];
            let proj = |row: usize| -> (f64, f64) {
                let wi: f64 = (0..n_in).map(|i| p[rg.w_ih.start + row * n_in + i] * x[i]).sum();
                let wh: f64 = (0..h).map(|i| p[rg.w_hh.start + row * h + i] * state[i]).sum();
                (wi + p[rg.b_ih.start + row], wh + p[rg.b_hh.start + row])
            };
            let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
            let next: Vec<f64> = (0..h)
                .map(|j| {
                    let (ir, hr) = proj(j);
                    let (iz, hz) = proj(h + j);
                    let (inn, hnn) = proj(2 * h + j);
                    let (rj, zj) = (sig(ir + hr), sig(iz + hz));
                    let nj = (inn + rj * hnn).tanh();
                    (1.0 - zj) * nj + zj * state[j]
                })
                .collect();
            out[(t * seqs + s) * h..(t * seqs + s + 1) * h].copy_from_slice(&next);
            state = next;
        }
    }
    out
}

#[test]
fn layout_counts_and_ranges() {
    let gru = Gru::new(7, 32);
    assert_eq!(gru.num_params(), 96 * 7 + 96 * 32 + 96 + 96);
    let r = gru.ranges();
    assert_eq!((r.w_ih, r.w_hh, r.b_ih, r.b_hh), (0..672, 672..3744, 3744..3840, 3840..3936));
}

#[test]
fn forward_matches_the_textbook_cell_on_every_kernel_path() {
    let mut rng = seed::rng(21, &[]);
    for (n_in, h, seqs, steps) in [(7, 32, 5, 9), (3, 5, 2, 4), (11, 40, 3, 6), (7, 8, 1, 1)] {
        let gru = Gru::new(n_in, h);
        let params: Vec<f64> = random_vec(gru.num_params(), 0.5, &mut rng);
        let input: Vec<f64> = random_vec(steps * seqs * n_in, 1.0, &mut rng);
        let h0: Vec<f64> = random_vec(seqs * h, 0.5, &mut rng);
        let resets = some_resets(steps, seqs);
        let want = naive(&gru, &params, &input, &h0, &resets);
        for kernel in Kernel::available() {
            let mut cache = GruCache::with_kernel(kernel);
            let got = gru.forward(&params, &input, &h0, &resets, &mut cache);
            for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!((g - w).abs() < 1e-12, "{kernel} ({n_in}, {h}) value {k}: {g} vs {w}");
            }
        }
    }
}

#[test]
fn sequences_are_independent_bit_for_bit() {
    // One sequence alone gives the same bits as inside a batch of them.
    let mut rng = seed::rng(22, &[]);
    let gru = Gru::new(7, 32);
    let params: Vec<f32> = random_vec(gru.num_params(), 0.3, &mut rng);
    let (seqs, steps) = (37, 5);
    let input: Vec<f32> = random_vec(steps * seqs * 7, 1.0, &mut rng);
    let h0: Vec<f32> = random_vec(seqs * 32, 0.5, &mut rng);
    let resets = some_resets(steps, seqs);
    let mut cache = GruCache::new();
    let batched = gru.forward(&params, &input, &h0, &resets, &mut cache).to_vec();
    let mut one = GruCache::new();
    for s in 0..seqs {
        let x: Vec<f32> = (0..steps).flat_map(|t| input[(t * seqs + s) * 7..(t * seqs + s + 1) * 7].to_vec()).collect();
        let rs: Vec<bool> = (0..steps).map(|t| resets[t * seqs + s]).collect();
        let out = gru.forward(&params, &x, &h0[s * 32..(s + 1) * 32], &rs, &mut one);
        for t in 0..steps {
            assert_eq!(&out[t * 32..(t + 1) * 32], &batched[(t * seqs + s) * 32..(t * seqs + s + 1) * 32], "{s} {t}");
        }
    }
}

#[test]
fn backward_matches_finite_differences_on_every_kernel_path() {
    let mut rng = seed::rng(23, &[]);
    for kernel in Kernel::available() {
        for (n_in, h, seqs, steps) in [(5, 6, 3, 7), (3, 33, 2, 4)] {
            let gru = Gru::new(n_in, h);
            let mut params: Vec<f64> = random_vec(gru.num_params(), 0.5, &mut rng);
            let input: Vec<f64> = random_vec(steps * seqs * n_in, 1.0, &mut rng);
            let h0: Vec<f64> = random_vec(seqs * h, 0.5, &mut rng);
            let resets = some_resets(steps, seqs);
            // L = Σ c ⊙ outputs over every step: each step's output is
            // both a loss term and the next step's state.
            let c: Vec<f64> = random_vec(steps * seqs * h, 1.0, &mut rng);
            let mut cache = GruCache::with_kernel(kernel);
            let loss = |p: &[f64], cache: &mut GruCache<f64>| -> f64 {
                gru.forward(p, &input, &h0, &resets, cache).iter().zip(&c).map(|(o, c)| o * c).sum()
            };
            let mut grad = vec![0.0; gru.num_params()];
            gru.forward(&params, &input, &h0, &resets, &mut cache);
            gru.backward(&params, &mut cache, &c, &mut grad);
            // With a step of 1e-5 the quotient's truncation error
            // (step² times the third derivative over 6) is ~1e-11, and
            // its rounding is bounded below.
            let step = 1e-5;
            for k in 0..params.len() {
                let p0 = params[k];
                params[k] = p0 + step;
                let up = loss(&params, &mut cache);
                params[k] = p0 - step;
                let down = loss(&params, &mut cache);
                params[k] = p0;
                let fd = (up - down) / (2.0 * step);
                let err = (fd - grad[k]).abs();
                // The difference quotient's own rounding: a few ulps of
                // the loss over the step.
                let rounding = 8.0 * f64::EPSILON * up.abs().max(down.abs()) / step;
                assert!(
                    err <= 1e-6 * (fd.abs() + grad[k].abs()) + rounding + 1e-10,
                    "{kernel} ({n_in}, {h}) param {k}: {fd} vs {}",
                    grad[k]
                );
            }
            // A second backward adds the same gradient again.
            let once = grad.clone();
            gru.forward(&params, &input, &h0, &resets, &mut cache);
            gru.backward(&params, &mut cache, &c, &mut grad);
            for (g2, g1) in grad.iter().zip(&once) {
                assert!((g2 - 2.0 * g1).abs() <= 1e-12 * g1.abs().max(1.0));
            }
        }
    }
}

#[test]
fn no_gradient_crosses_a_reset() {
    // With a reset at every step, each output depends on its own input
    // alone: the gradient equals the sum of one-step gradients.
    let mut rng = seed::rng(24, &[]);
    let gru = Gru::new(4, 6);
    let params: Vec<f64> = random_vec(gru.num_params(), 0.5, &mut rng);
    let (seqs, steps) = (2, 3);
    let input: Vec<f64> = random_vec(steps * seqs * 4, 1.0, &mut rng);
    let c: Vec<f64> = random_vec(steps * seqs * 6, 1.0, &mut rng);
    let h0 = vec![0.7; seqs * 6];
    let mut cache = GruCache::new();
    let mut grad = vec![0.0; gru.num_params()];
    gru.forward(&params, &input, &h0, &vec![true; steps * seqs], &mut cache);
    gru.backward(&params, &mut cache, &c, &mut grad);
    let mut sum = vec![0.0; gru.num_params()];
    for row in 0..steps * seqs {
        gru.forward(&params, &input[row * 4..(row + 1) * 4], &[0.0; 6], &[false], &mut cache);
        gru.backward(&params, &mut cache, &c[row * 6..(row + 1) * 6], &mut sum);
    }
    for (a, b) in grad.iter().zip(&sum) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
}

#[test]
fn every_kernel_path_agrees_with_the_portable_one() {
    let mut rng = seed::rng(25, &[]);
    let gru = Gru::new(7, 32);
    let params: Vec<f32> = random_vec(gru.num_params(), 0.3, &mut rng);
    let (seqs, steps) = (9, 16);
    let input: Vec<f32> = random_vec(steps * seqs * 7, 1.0, &mut rng);
    let h0: Vec<f32> = random_vec(seqs * 32, 0.5, &mut rng);
    let resets = some_resets(steps, seqs);
    let c: Vec<f32> = random_vec(steps * seqs * 32, 1.0, &mut rng);
    let pass = |kernel: Kernel| {
        let mut cache = GruCache::with_kernel(kernel);
        let out = gru.forward(&params, &input, &h0, &resets, &mut cache).to_vec();
        let mut grad = vec![0.0; gru.num_params()];
        gru.backward(&params, &mut cache, &c, &mut grad);
        (out, grad)
    };
    let (out0, grad0) = pass(Kernel::PORTABLE);
    let mut fused: Option<(Vec<f32>, Vec<f32>)> = None;
    for kernel in Kernel::available() {
        let (out, grad) = pass(kernel);
        // A few f32 ulps per fused product, carried through 16 steps.
        for (what, x, x0, tol) in [("output", &out, &out0, 1e-5), ("gradient", &grad, &grad0, 1e-4)] {
            for (k, (a, b)) in x.iter().zip(x0.iter()).enumerate() {
                assert!((a - b).abs() <= tol * (1.0 + b.abs()), "{kernel} {what} {k}: {a} vs portable {b}");
            }
        }
        if kernel.fused() {
            match &fused {
                Some(f) => assert_eq!((&out, &grad), (&f.0, &f.1), "{kernel}"),
                None => fused = Some((out, grad)),
            }
        }
    }
}

#[test]
fn orthogonal_init_is_orthonormal_with_zero_biases_and_seeded() {
    let gru = Gru::new(7, 32);
    let p: Vec<f64> = gru.init_orthogonal(&mut seed::rng(26, &[]));
    let r = gru.ranges();
    // 96 × 7 and 96 × 32 are tall: WᵀW = I.
    for (range, cols) in [(r.w_ih.clone(), 7), (r.w_hh.clone(), 32)] {
        let w = nalgebra::DMatrix::from_row_slice(96, cols, &p[range]);
        let err = (w.transpose() * &w - nalgebra::DMatrix::<f64>::identity(cols, cols)).abs().max();
        assert!(err < 1e-12, "{err}");
    }
    assert!(p[r.b_ih.start..].iter().all(|&b| b == 0.0));
    let again: Vec<f64> = gru.init_orthogonal(&mut seed::rng(26, &[]));
    assert_eq!(p, again);
}
