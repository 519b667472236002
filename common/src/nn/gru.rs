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
mod tests;
