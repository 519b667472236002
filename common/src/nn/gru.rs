//! A gated recurrent unit (GRU) layer over one flat parameter slice, run
//! over a batch of sequences, with its backward pass through time.
//!
//! The cell is PyTorch's `torch.nn.GRU` (Cho et al. 2014, "Learning Phrase
//! Representations using RNN Encoder–Decoder", eq. 5–8, with the reset gate
//! applied after the recurrent product as PyTorch and cuDNN do): for the
//! input `x` and the state `h` entering a step,
//!
//! ```text
//! r  = σ(W_ir x + b_ir + W_hr h + b_hr)
//! z  = σ(W_iz x + b_iz + W_hz h + b_hz)
//! n  = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))
//! h' = (1 − z) ⊙ n + z ⊙ h
//! ```
//!
//! and `h'` is both the step's output and the state the next step starts
//! from. `tanh` is [`Real::tanh`] (the fast rational form in `f32`), `σ` is
//! `1 / (1 + e^−x)`.
//!
//! # Layout
//!
//! - Parameters: `W_ih` (`3H × in`, row-major, gate blocks `r`, `z`, `n`
//!   from the top), then `W_hh` (`3H × H`), then `b_ih` (`3H`), then `b_hh`
//!   (`3H`): PyTorch's `weight_ih_l0`, `weight_hh_l0`, `bias_ih_l0`,
//!   `bias_hh_l0` ([`Gru::ranges`]).
//! - A batch of `S` sequences of `L` steps is **time-major**: the inputs
//!   are `[t][s][in]`, the outputs `[t][s][H]`, so that the samples of one
//!   step are contiguous and every step is one call of the dense kernels.
//!   The initial states are `[s][H]`.
//! - `resets[t][s]` zeroes sequence `s`'s state before step `t`: an episode
//!   ended at step `t − 1` inside the sequence. No gradient flows across a
//!   reset.
//!
//! # Backward pass
//!
//! Backpropagation through time over the `L` steps of each sequence: from
//! the last step to the first, `dh = dL/dh'_t + (what step t + 1 sends
//! back)`, and with the gates' pre-activations `a_r, a_z, a_n`:
//!
//! ```text
//! dn   = dh ⊙ (1 − z)            dz   = dh ⊙ (h − n)
//! da_n = dn ⊙ (1 − n²)           da_z = dz ⊙ z (1 − z)
//! da_r = da_n ⊙ (W_hn h + b_hn) ⊙ r (1 − r)
//! dh_prev = dh ⊙ z + W_hrᵀ da_r + W_hzᵀ da_z + W_hnᵀ (da_n ⊙ r)
//! ```
//!
//! The weight and bias gradients are the sums of the outer products over
//! every step and sequence, taken once at the end in a fixed order (the
//! first step's samples first). The initial states are inputs of the
//! truncated sequence: no gradient is taken with respect to them, which is
//! what truncated backpropagation through time means. Nor is one taken with
//! respect to the layer's input, since the GRU is the network's input layer.
//!
//! The products run on the register-blocked kernels of `dense` through the
//! cache's [`Kernel`], like the MLP's; the gates are plain elementwise code
//! with nothing fused, so the kernel paths differ only where the dense
//! kernels fuse.

use std::ops::Range;

use super::dense::{EPI_NONE, Rows, column_sums, outer, transpose};
use super::kernel::{Kernel, KernelOp, Lanes};
use super::mlp::orthogonal;
use super::real::Real;
use crate::seed::Rng;

/// The shape of a GRU layer: input width and state width.
///
/// The parameters live in a flat slice laid out as [`Gru::ranges`] says, so
/// that one `Gru` describes any number of parameter vectors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Gru {
    /// Values per input.
    input: usize,
    /// Values of the state (and of the output).
    hidden: usize,
}

/// Where the GRU's four tensors live in its flat parameters.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GruRanges {
    /// `W_ih`, `3H × in`, gate blocks `r`, `z`, `n`.
    pub w_ih: Range<usize>,
    /// `W_hh`, `3H × H`, the same blocks.
    pub w_hh: Range<usize>,
    /// `b_ih`, `3H`.
    pub b_ih: Range<usize>,
    /// `b_hh`, `3H`.
    pub b_hh: Range<usize>,
}

/// What the backward pass needs of the last forward pass, the passes'
/// scratch, and the kernel path both run on. Buffers grow to the largest
/// batch seen and are then reused.
#[derive(Clone, Debug, Default)]
pub struct GruCache<T> {
    /// The kernel path of the passes.
    kernel: Kernel,
    /// Sequences of the last forward pass.
    seqs: usize,
    /// Steps of the last forward pass.
    steps: usize,
    /// The inputs, `[t][s][in]`.
    x: Vec<T>,
    /// The resets, `[t][s]`.
    resets: Vec<bool>,
    /// The state entering each step (after its reset), `[t][s][H]`.
    h_prev: Vec<T>,
    /// The outputs, `[t][s][H]`.
    out: Vec<T>,
    /// Reset gates, `[t][s][H]`.
    r: Vec<T>,
    /// Update gates, `[t][s][H]`.
    z: Vec<T>,
    /// Candidate states, `[t][s][H]`.
    n: Vec<T>,
    /// `W_hn h + b_hn`, `[t][s][H]`.
    hn: Vec<T>,
    /// The input projections `W_ih x + b_ih` of every step, `[t][s][3H]`.
    gi: Vec<T>,
    /// One step's recurrent projection `W_hh h + b_hh`, `[s][3H]`.
    gh: Vec<T>,
    /// `W_ihᵀ`, `in × 3H`.
    w_ih_t: Vec<T>,
    /// `W_hhᵀ`, `H × 3H`.
    w_hh_t: Vec<T>,
    /// dL/d(input projection), `[t][s][3H]`.
    d_gi: Vec<T>,
    /// dL/d(recurrent projection), `[t][s][3H]`.
    d_gh: Vec<T>,
    /// dL/d(state leaving the step being back-propagated), `[s][H]`.
    dh: Vec<T>,
    /// The same for the step before, written while `dh` is read.
    dh_below: Vec<T>,
    /// `dh ⊙ z` of the step being back-propagated, `[s][H]`.
    dh_direct: Vec<T>,
    /// A weight gradient laid out `[in][3H]`, before it is added transposed.
    grad_t: Vec<T>,
}

impl<T: Real> GruCache<T> {
    /// An empty cache on the process's [`Kernel::active`] path.
    pub fn new() -> Self {
        GruCache::with_kernel(Kernel::active())
    }

    /// An empty cache whose passes run on `kernel`.
    pub fn with_kernel(kernel: Kernel) -> Self {
        GruCache {
            kernel,
            seqs: 0,
            steps: 0,
            x: Vec::new(),
            resets: Vec::new(),
            h_prev: Vec::new(),
            out: Vec::new(),
            r: Vec::new(),
            z: Vec::new(),
            n: Vec::new(),
            hn: Vec::new(),
            gi: Vec::new(),
            gh: Vec::new(),
            w_ih_t: Vec::new(),
            w_hh_t: Vec::new(),
            d_gi: Vec::new(),
            d_gh: Vec::new(),
            dh: Vec::new(),
            dh_below: Vec::new(),
            dh_direct: Vec::new(),
            grad_t: Vec::new(),
        }
    }

    /// The kernel path of the passes.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Runs later passes on `kernel`.
    pub fn set_kernel(&mut self, kernel: Kernel) {
        self.kernel = kernel;
    }

    /// The outputs of the last forward pass, `[t][s][H]`.
    pub fn output(&self) -> &[T] {
        &self.out
    }
}

impl Gru {
    /// A GRU from `input` values to a state of `hidden`.
    ///
    /// # Panics
    /// If either width is zero.
    pub fn new(input: usize, hidden: usize) -> Self {
        assert!(input > 0 && hidden > 0, "GRU widths must be positive, got {input} and {hidden}");
        Gru { input, hidden }
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.input
    }

    /// State (and output) width.
    pub fn hidden_dim(&self) -> usize {
        self.hidden
    }

    /// Number of parameters: `3H · (in + H + 2)`.
    pub fn num_params(&self) -> usize {
        3 * self.hidden * (self.input + self.hidden + 2)
    }

    /// Where each tensor lives in the flat parameters.
    pub fn ranges(&self) -> GruRanges {
        let g3 = 3 * self.hidden;
        let w_ih = 0..g3 * self.input;
        let w_hh = w_ih.end..w_ih.end + g3 * self.hidden;
        let b_ih = w_hh.end..w_hh.end + g3;
        let b_hh = b_ih.end..b_ih.end + g3;
        GruRanges { w_ih, w_hh, b_ih, b_hh }
    }

    /// Fresh parameters: `W_ih` and `W_hh` each orthogonal with gain 1
    /// (drawn from `rng` in that order, as [`super::Mlp::init_orthogonal`]
    /// draws a layer), zero biases, as CleanRL's `ppo_atari_lstm.py`
    /// initialises its recurrent layer (`nn.init.orthogonal_(param, 1.0)`
    /// for the weights, `nn.init.constant_(param, 0)` for the biases).
    pub fn init_orthogonal<T: Real>(&self, rng: &mut Rng) -> Vec<T> {
        let mut params = vec![T::ZERO; self.num_params()];
        let ranges = self.ranges();
        for (range, cols) in [(ranges.w_ih, self.input), (ranges.w_hh, self.hidden)] {
            let w = orthogonal(3 * self.hidden, cols, 1.0, rng);
            for (k, p) in params[range].iter_mut().enumerate() {
                *p = T::from_f64(w[(k / cols, k % cols)]);
            }
        }
        params
    }

    /// Runs the layer over `S` sequences: `input` is `[t][s][in]`, `h0` the
    /// states they start from (`[s][H]`), `resets[t][s]` zeroes a state
    /// before step `t`. Returns the outputs (`[t][s][H]`; the last step's
    /// are the states the sequences end in), keeping in `cache` what
    /// [`Gru::backward`] needs. Runs on the cache's kernel path.
    ///
    /// # Panics
    /// If `params` has the wrong length, `h0` is not a whole number of
    /// states, or `input` and `resets` do not describe whole steps of the
    /// `S` sequences.
    pub fn forward<'c, T: Real>(
        &self,
        params: &[T],
        input: &[T],
        h0: &[T],
        resets: &[bool],
        cache: &'c mut GruCache<T>,
    ) -> &'c [T] {
        assert_eq!(params.len(), self.num_params(), "GRU parameter length");
        assert!(!h0.is_empty() && h0.len().is_multiple_of(self.hidden), "initial state length {}", h0.len());
        let seqs = h0.len() / self.hidden;
        assert_eq!(input.len() % (self.input * seqs), 0, "input length {} for {seqs} sequences", input.len());
        let steps = input.len() / (self.input * seqs);
        assert_eq!(resets.len(), steps * seqs, "resets length for {steps} steps of {seqs} sequences");
        let kernel = cache.kernel;
        kernel.run(ForwardOp { gru: self, params, input, h0, resets, cache: &mut *cache });
        cache.output()
    }

    /// Back-propagates `d_output` = dL/d(outputs) (`[t][s][H]`) through the
    /// steps `cache` holds from the last [`Gru::forward`] (run with the same
    /// `params`) and **adds** dL/d(params) into `grad`.
    ///
    /// # Panics
    /// If the lengths of `params`, `grad` or `d_output` do not match the
    /// layer and the cached batch.
    pub fn backward<T: Real>(&self, params: &[T], cache: &mut GruCache<T>, d_output: &[T], grad: &mut [T]) {
        assert_eq!(params.len(), self.num_params(), "GRU parameter length");
        assert_eq!(grad.len(), self.num_params(), "GRU gradient length");
        assert_eq!(cache.x.len(), cache.seqs * cache.steps * self.input, "backward needs a forward pass of this GRU");
        assert_eq!(d_output.len(), cache.out.len(), "d_output length for the cached batch");
        let kernel = cache.kernel;
        kernel.run(BackwardOp { gru: self, params, cache, d_output, grad });
    }
}

/// `1 / (1 + e^−x)`; 0 or 1 where `e^−x` overflows or vanishes, never NaN
/// for a finite `x`.
#[inline(always)]
fn sigmoid<T: Real>(x: T) -> T {
    T::ONE / (T::ONE + (-x).exp())
}

/// [`Gru::forward`] as a kernel operation.
struct ForwardOp<'a, T> {
    gru: &'a Gru,
    params: &'a [T],
    input: &'a [T],
    h0: &'a [T],
    resets: &'a [bool],
    cache: &'a mut GruCache<T>,
}

impl<T: Real> KernelOp for ForwardOp<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<S: pulp::Simd>(self, lanes: Lanes<S>) {
        let ForwardOp { gru, params, input, h0, resets, cache } = self;
        let (n_in, h) = (gru.input, gru.hidden);
        let g3 = 3 * h;
        let seqs = h0.len() / h;
        let rows = input.len() / n_in;
        let steps = rows / seqs;
        let ranges = gru.ranges();
        let GruCache {
            seqs: c_seqs,
            steps: c_steps,
            x,
            resets: c_resets,
            h_prev,
            out,
            r,
            z,
            n,
            hn,
            gi,
            gh,
            w_ih_t,
            w_hh_t,
            ..
        } = cache;
        (*c_seqs, *c_steps) = (seqs, steps);
        x.clear();
        x.extend_from_slice(input);
        c_resets.clear();
        c_resets.extend_from_slice(resets);
        w_ih_t.resize(n_in * g3, T::ZERO);
        transpose(&params[ranges.w_ih.clone()], g3, n_in, w_ih_t);
        w_hh_t.resize(h * g3, T::ZERO);
        transpose(&params[ranges.w_hh.clone()], g3, h, w_hh_t);
        // Every step's input projection at once: it does not depend on the state.
        gi.resize(rows * g3, T::ZERO);
        let b_ih = &params[ranges.b_ih.clone()];
        Rows { a: input, m: n_in, mat: w_ih_t, n: g3, init: Some(b_ih) }.run::<S, EPI_NONE>(lanes, &[], gi);
        for v in [&mut *h_prev, &mut *out, &mut *r, &mut *z, &mut *n, &mut *hn] {
            v.resize(rows * h, T::ZERO);
        }
        gh.resize(seqs * g3, T::ZERO);
        let b_hh = &params[ranges.b_hh.clone()];
        let block = seqs * h;
        for t in 0..steps {
            let at = t * block;
            let (done, now) = out.split_at_mut(at);
            let prev: &[T] = if t == 0 { h0 } else { &done[at - block..] };
            let hp = &mut h_prev[at..at + block];
            hp.copy_from_slice(prev);
            for s in 0..seqs {
                if resets[t * seqs + s] {
                    hp[s * h..(s + 1) * h].fill(T::ZERO);
                }
            }
            Rows { a: hp, m: h, mat: w_hh_t, n: g3, init: Some(b_hh) }.run::<S, EPI_NONE>(lanes, &[], gh);
            for s in 0..seqs {
                let gi_row = &gi[(t * seqs + s) * g3..(t * seqs + s + 1) * g3];
                let gh_row = &gh[s * g3..(s + 1) * g3];
                for j in 0..h {
                    let k = s * h + j;
                    let rj = sigmoid(gi_row[j] + gh_row[j]);
                    let zj = sigmoid(gi_row[h + j] + gh_row[h + j]);
                    let hnj = gh_row[2 * h + j];
                    let nj = (gi_row[2 * h + j] + rj * hnj).tanh();
                    now[k] = (T::ONE - zj) * nj + zj * hp[k];
                    r[at + k] = rj;
                    z[at + k] = zj;
                    n[at + k] = nj;
                    hn[at + k] = hnj;
                }
            }
        }
    }
}

/// [`Gru::backward`] as a kernel operation.
struct BackwardOp<'a, T> {
    gru: &'a Gru,
    params: &'a [T],
    cache: &'a mut GruCache<T>,
    d_output: &'a [T],
    grad: &'a mut [T],
}

impl<T: Real> KernelOp for BackwardOp<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<S: pulp::Simd>(self, lanes: Lanes<S>) {
        let BackwardOp { gru, params, cache, d_output, grad } = self;
        let (n_in, h) = (gru.input, gru.hidden);
        let g3 = 3 * h;
        let ranges = gru.ranges();
        let GruCache {
            seqs, steps, x, resets, h_prev, r, z, n, hn, d_gi, d_gh, dh, dh_below, dh_direct, grad_t, ..
        } = cache;
        let (seqs, steps) = (*seqs, *steps);
        let rows = seqs * steps;
        let block = seqs * h;
        d_gi.resize(rows * g3, T::ZERO);
        d_gh.resize(rows * g3, T::ZERO);
        dh.clear();
        dh.resize(block, T::ZERO);
        dh_below.resize(block, T::ZERO);
        dh_direct.resize(block, T::ZERO);
        let w_hh = &params[ranges.w_hh.clone()];
        for t in (0..steps).rev() {
            let at = t * block;
            for s in 0..seqs {
                let row = (t * seqs + s) * g3;
                for j in 0..h {
                    let (k, i) = (s * h + j, at + s * h + j);
                    let d = dh[k] + d_output[i];
                    let (rj, zj, nj) = (r[i], z[i], n[i]);
                    let dn = d * (T::ONE - zj);
                    let dz = d * (h_prev[i] - nj);
                    let da_n = dn * (T::ONE - nj * nj);
                    let da_r = da_n * hn[i] * (rj * (T::ONE - rj));
                    let da_z = dz * (zj * (T::ONE - zj));
                    d_gi[row + j] = da_r;
                    d_gi[row + h + j] = da_z;
                    d_gi[row + 2 * h + j] = da_n;
                    d_gh[row + j] = da_r;
                    d_gh[row + h + j] = da_z;
                    d_gh[row + 2 * h + j] = da_n * rj;
                    dh_direct[k] = d * zj;
                }
            }
            if t == 0 {
                // The initial states are inputs of the truncated sequence.
                break;
            }
            let d_gh_t = &d_gh[t * seqs * g3..(t + 1) * seqs * g3];
            Rows { a: d_gh_t, m: g3, mat: w_hh, n: h, init: None }.run::<S, EPI_NONE>(lanes, &[], dh_below);
            for s in 0..seqs {
                let row = &mut dh_below[s * h..(s + 1) * h];
                if resets[t * seqs + s] {
                    // The state entering step t was a constant zero.
                    row.fill(T::ZERO);
                } else {
                    for (v, &direct) in row.iter_mut().zip(&dh_direct[s * h..(s + 1) * h]) {
                        *v += direct;
                    }
                }
            }
            std::mem::swap(dh, dh_below);
        }
        column_sums::<T>(d_gi, g3, rows, &mut grad[ranges.b_ih.clone()]);
        column_sums::<T>(d_gh, g3, rows, &mut grad[ranges.b_hh.clone()]);
        // The weight gradients along their wider side, as the MLP's.
        for (range, a, d, cols) in [(ranges.w_ih, &*x, &*d_gi, n_in), (ranges.w_hh, &*h_prev, &*d_gh, h)] {
            if cols >= g3 {
                outer::<T, S, true>(lanes, d, g3, a, cols, rows, &mut grad[range]);
            } else {
                grad_t.resize(cols * g3, T::ZERO);
                outer::<T, S, false>(lanes, a, cols, d, g3, rows, grad_t);
                let g = &mut grad[range];
                for i in 0..cols {
                    for j in 0..g3 {
                        g[j * cols + i] += grad_t[i * g3 + j];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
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
            let x: Vec<f32> =
                (0..steps).flat_map(|t| input[(t * seqs + s) * 7..(t * seqs + s + 1) * 7].to_vec()).collect();
            let rs: Vec<bool> = (0..steps).map(|t| resets[t * seqs + s]).collect();
            let out = gru.forward(&params, &x, &h0[s * 32..(s + 1) * 32], &rs, &mut one);
            for t in 0..steps {
                assert_eq!(
                    &out[t * 32..(t + 1) * 32],
                    &batched[(t * seqs + s) * 32..(t * seqs + s + 1) * 32],
                    "{s} {t}"
                );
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
}
