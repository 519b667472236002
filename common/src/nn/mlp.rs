//! A multi-layer perceptron with tanh hidden layers and a linear output,
//! over one flat parameter slice, with a batched forward and backward pass.
//!
//! Activations are stored **sample-major** (`[sample][feature]`), like the
//! public interface, and every pass is made of the register-blocked kernels
//! of `dense`, so a batched forward equals a per-sample forward bit for bit,
//! and the kernel paths of [`super::Kernel`] differ only in whether each
//! `a·b + c` is fused.

use std::ops::Range;

use nalgebra::DMatrix;
use rand::RngExt;
use rand_distr::StandardNormal;

use super::dense::{EPI_NONE, EPI_TANH, EPI_TANH_SLOPE, Rows, column_sums, outer, transpose};
use super::kernel::{Kernel, KernelOp, Lanes};
use super::real::Real;
use crate::seed::Rng;

/// The shape of an MLP: layer widths from the input to the output.
///
/// The parameters are not stored here but in a flat slice laid out as
/// described at [`Mlp::layer_ranges`], so that one `Mlp` describes any number
/// of parameter vectors (the current policy, a gradient, an Adam moment).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mlp {
    /// `sizes[0]` is the input width, `sizes[l + 1]` the output width of
    /// layer `l`; every layer but the last is followed by tanh.
    sizes: Vec<usize>,
}

/// Activations of the last forward pass, kept for the backward pass, plus
/// the passes' scratch, and the kernel path both run on. Buffers grow to the
/// largest batch seen and are then reused, so a warmed-up cache makes no
/// allocation.
#[derive(Clone, Debug, Default)]
pub struct MlpCache<T> {
    /// The kernel path of the passes.
    kernel: Kernel,
    /// Batch size of the last forward pass.
    batch: usize,
    /// `acts[0]` is the input, `acts[l + 1]` the output of layer `l` (after
    /// tanh for hidden layers, linear for the last), each sample-major.
    acts: Vec<Vec<T>>,
    /// The transposed weights `Wᵀ` of the layer being run forward.
    weights_t: Vec<T>,
    /// dL/d(pre-activation) of the layer being back-propagated, `[sample][unit]`.
    delta: Vec<T>,
    /// The same for the layer below, written while `delta` is read.
    delta_below: Vec<T>,
    /// A weight gradient laid out `[in][out]`, before it is added transposed.
    grad_t: Vec<T>,
}

impl<T: Real> MlpCache<T> {
    /// An empty cache on the process's [`Kernel::active`] path; the first
    /// forward pass sizes it.
    pub fn new() -> Self {
        MlpCache::with_kernel(Kernel::active())
    }

    /// An empty cache whose passes run on `kernel`.
    pub fn with_kernel(kernel: Kernel) -> Self {
        MlpCache {
            kernel,
            batch: 0,
            acts: Vec::new(),
            weights_t: Vec::new(),
            delta: Vec::new(),
            delta_below: Vec::new(),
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

    /// Batch size of the last forward pass (0 before the first).
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The network output of the last forward pass, sample-major
    /// (`batch × output width`; empty before the first).
    pub fn output(&self) -> &[T] {
        self.acts.last().map_or(&[], Vec::as_slice)
    }
}

impl Mlp {
    /// An MLP with the given layer widths, input first.
    ///
    /// # Panics
    /// If fewer than two widths are given or any width is zero.
    pub fn new(sizes: &[usize]) -> Self {
        assert!(sizes.len() >= 2, "an MLP needs an input and an output width, got {sizes:?}");
        assert!(sizes.iter().all(|&n| n > 0), "MLP widths must be positive, got {sizes:?}");
        Mlp { sizes: sizes.to_vec() }
    }

    /// Layer widths, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Number of affine layers (one less than the number of widths).
    pub fn num_layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Total number of parameters: `Σ (in + 1) · out` over the layers.
    pub fn num_params(&self) -> usize {
        self.sizes.windows(2).map(|w| (w[0] + 1) * w[1]).sum()
    }

    /// Where layer `layer`'s weights and bias live in the flat parameters.
    ///
    /// Layers are stored in order from the input. Each is its weight matrix,
    /// row-major `[out][in]` (so `W[j][i]` is at `weights.start + j * n_in + i`,
    /// PyTorch's `nn.Linear.weight` layout), immediately followed by its bias
    /// `[out]`.
    ///
    /// # Panics
    /// If `layer >= self.num_layers()`.
    pub fn layer_ranges(&self, layer: usize) -> (Range<usize>, Range<usize>) {
        assert!(layer < self.num_layers(), "layer {layer} of a {}-layer MLP", self.num_layers());
        let start: usize = self.sizes[..=layer].windows(2).map(|w| (w[0] + 1) * w[1]).sum();
        let (n_in, n_out) = (self.sizes[layer], self.sizes[layer + 1]);
        let bias_start = start + n_in * n_out;
        (start..bias_start, bias_start..bias_start + n_out)
    }

    /// Fresh parameters with orthogonal weights scaled by `gains[layer]` and
    /// zero biases, as the OpenAI baselines' `ortho_init` and CleanRL's
    /// `layer_init` (`torch.nn.init.orthogonal_`, Saxe et al. 2014).
    ///
    /// Follows `torch.nn.init.orthogonal_`: draw an `out × in` matrix of
    /// standard normals (row-major, layer by layer, from `rng`), transpose it
    /// if it is wide, take the QR decomposition, fix the signs of Q's columns
    /// so that R has a non-negative diagonal (which makes Q uniformly
    /// distributed, Mezzadri 2007), transpose back, and scale by the gain.
    /// A tall weight (`out ≥ in`) then has `WᵀW = gain²·I`, a wide one
    /// `WWᵀ = gain²·I`. Initialisation is done in `f64` and rounded to `T`.
    ///
    /// # Panics
    /// If `gains.len() != self.num_layers()`.
    pub fn init_orthogonal<T: Real>(&self, gains: &[f64], rng: &mut Rng) -> Vec<T> {
        assert_eq!(gains.len(), self.num_layers(), "one gain per layer");
        let mut params = vec![T::ZERO; self.num_params()];
        for (layer, &gain) in gains.iter().enumerate() {
            let (n_in, n_out) = (self.sizes[layer], self.sizes[layer + 1]);
            let w = orthogonal(n_out, n_in, gain, rng);
            let (weights, _bias) = self.layer_ranges(layer);
            for (k, p) in params[weights].iter_mut().enumerate() {
                *p = T::from_f64(w[(k / n_in, k % n_in)]);
            }
        }
        params
    }

    /// Runs the network on a sample-major batch `input` (`B × input_dim`) and
    /// returns the output (`B × output_dim`, sample-major), keeping in `cache`
    /// what [`Mlp::backward`] needs. Runs on the cache's kernel path.
    ///
    /// # Panics
    /// If `params` has the wrong length or `input.len()` is not a multiple of
    /// the input width.
    pub fn forward<'c, T: Real>(&self, params: &[T], input: &[T], cache: &'c mut MlpCache<T>) -> &'c [T] {
        assert_eq!(params.len(), self.num_params(), "MLP parameter length");
        let n_in = self.input_dim();
        assert_eq!(input.len() % n_in, 0, "input length {} is not a multiple of {n_in}", input.len());
        let kernel = cache.kernel;
        kernel.run(ForwardOp { mlp: self, params, input, cache: &mut *cache });
        cache.output()
    }

    /// Back-propagates `d_output` = dL/d(output) (sample-major, `B × output_dim`)
    /// through the activations `cache` holds from the last [`Mlp::forward`]
    /// (which must have been run with the same `params`), and **adds**
    /// dL/d(params) into `grad` (same flat layout as `params`).
    ///
    /// With `z = W x + b` and `y = tanh(z)`: `dL/dW = δ xᵀ`, `dL/db = Σ δ`
    /// over the batch, and the layer below gets `δ' = (Wᵀ δ) ⊙ (1 − y²)`,
    /// using `tanh' = 1 − tanh²` on the stored output.
    ///
    /// # Panics
    /// If the lengths of `params`, `grad` or `d_output` do not match the
    /// network and the cached batch.
    pub fn backward<T: Real>(&self, params: &[T], cache: &mut MlpCache<T>, d_output: &[T], grad: &mut [T]) {
        assert_eq!(params.len(), self.num_params(), "MLP parameter length");
        assert_eq!(grad.len(), self.num_params(), "MLP gradient length");
        let batch = cache.batch;
        assert_eq!(cache.acts.len(), self.num_layers() + 1, "backward needs a forward pass of this MLP first");
        assert_eq!(d_output.len(), batch * self.output_dim(), "d_output length for batch {batch}");
        let kernel = cache.kernel;
        kernel.run(BackwardOp { mlp: self, params, cache, d_output, grad, d_input: None });
    }

    /// [`Mlp::backward`], and also **writes** dL/d(input) (sample-major,
    /// `B × input_dim`) into `d_input`: `δ₀ᵀ W₀` of the first layer's
    /// `δ₀`, for a layer below the MLP (the policy's GRU).
    ///
    /// # Panics
    /// As [`Mlp::backward`], and if `d_input` is not `B × input_dim` long.
    pub fn backward_to_input<T: Real>(
        &self,
        params: &[T],
        cache: &mut MlpCache<T>,
        d_output: &[T],
        grad: &mut [T],
        d_input: &mut [T],
    ) {
        assert_eq!(d_input.len(), cache.batch * self.input_dim(), "d_input length for batch {}", cache.batch);
        assert_eq!(params.len(), self.num_params(), "MLP parameter length");
        assert_eq!(grad.len(), self.num_params(), "MLP gradient length");
        assert_eq!(cache.acts.len(), self.num_layers() + 1, "backward needs a forward pass of this MLP first");
        assert_eq!(d_output.len(), cache.batch * self.output_dim(), "d_output length for batch {}", cache.batch);
        let kernel = cache.kernel;
        kernel.run(BackwardOp { mlp: self, params, cache, d_output, grad, d_input: Some(d_input) });
    }
}

/// [`Mlp::forward`] as a kernel operation.
struct ForwardOp<'a, T> {
    mlp: &'a Mlp,
    params: &'a [T],
    input: &'a [T],
    cache: &'a mut MlpCache<T>,
}

impl<T: Real> KernelOp for ForwardOp<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<S: pulp::Simd>(self, lanes: Lanes<S>) {
        let ForwardOp { mlp, params, input, cache } = self;
        let layers = mlp.num_layers();
        let batch = input.len() / mlp.input_dim();
        cache.batch = batch;
        cache.acts.resize_with(layers + 1, Vec::new);
        cache.acts[0].clear();
        cache.acts[0].extend_from_slice(input);
        for layer in 0..layers {
            let (weights, bias) = mlp.layer_ranges(layer);
            let (n_in, n_out) = (mlp.sizes[layer], mlp.sizes[layer + 1]);
            cache.weights_t.resize(n_in * n_out, T::ZERO);
            transpose(&params[weights], n_out, n_in, &mut cache.weights_t);
            let (below, above) = cache.acts.split_at_mut(layer + 1);
            let (x, y) = (&below[layer], &mut above[0]);
            y.resize(batch * n_out, T::ZERO);
            let rows = Rows { a: x, m: n_in, mat: &cache.weights_t, n: n_out, init: Some(&params[bias]) };
            if layer + 1 < layers {
                rows.run::<S, EPI_TANH>(lanes, &[], y);
            } else {
                rows.run::<S, EPI_NONE>(lanes, &[], y);
            }
        }
    }
}

/// [`Mlp::backward`] as a kernel operation.
struct BackwardOp<'a, T> {
    mlp: &'a Mlp,
    params: &'a [T],
    cache: &'a mut MlpCache<T>,
    d_output: &'a [T],
    grad: &'a mut [T],
    /// Where dL/d(input) goes, if wanted.
    d_input: Option<&'a mut [T]>,
}

impl<T: Real> KernelOp for BackwardOp<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<S: pulp::Simd>(self, lanes: Lanes<S>) {
        let BackwardOp { mlp, params, cache, d_output, grad, mut d_input } = self;
        let batch = cache.batch;
        let MlpCache { acts, delta, delta_below, grad_t, .. } = cache;
        delta.clear();
        delta.extend_from_slice(d_output);
        for layer in (0..mlp.num_layers()).rev() {
            let (weights, bias) = mlp.layer_ranges(layer);
            let (n_in, n_out) = (mlp.sizes[layer], mlp.sizes[layer + 1]);
            let x = &acts[layer];
            column_sums::<T>(delta, n_out, batch, &mut grad[bias]);
            if n_in >= n_out {
                // `[out][in]`, the layout of the gradient itself.
                outer::<T, S, true>(lanes, delta, n_out, x, n_in, batch, &mut grad[weights.clone()]);
            } else {
                grad_t.resize(n_in * n_out, T::ZERO);
                outer::<T, S, false>(lanes, x, n_in, delta, n_out, batch, grad_t);
                let g = &mut grad[weights.clone()];
                for i in 0..n_in {
                    for j in 0..n_out {
                        g[j * n_in + i] += grad_t[i * n_out + j];
                    }
                }
            }
            if layer > 0 {
                // The input of this layer is the tanh output of the one below.
                delta_below.resize(batch * n_in, T::ZERO);
                let rows = Rows { a: delta, m: n_out, mat: &params[weights], n: n_in, init: None };
                rows.run::<S, EPI_TANH_SLOPE>(lanes, x, delta_below);
                std::mem::swap(delta, delta_below);
            } else if let Some(d_input) = d_input.as_deref_mut() {
                let rows = Rows { a: delta, m: n_out, mat: &params[weights], n: n_in, init: None };
                rows.run::<S, EPI_NONE>(lanes, &[], d_input);
            }
        }
    }
}

/// A `rows × cols` matrix with orthonormal rows or columns (whichever are
/// fewer) times `gain`; see [`Mlp::init_orthogonal`].
pub(super) fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Rng) -> DMatrix<f64> {
    let draws: Vec<f64> = (0..rows * cols).map(|_| rng.sample(StandardNormal)).collect();
    let a = DMatrix::from_row_slice(rows, cols, &draws);
    let wide = rows < cols;
    let tall = if wide { a.transpose() } else { a };
    let qr = tall.qr();
    let (mut q, r) = (qr.q(), qr.r());
    for c in 0..q.ncols() {
        // torch multiplies by sign(diag R); a zero diagonal has probability 0.
        if r[(c, c)] < 0.0 {
            q.column_mut(c).neg_mut();
        }
    }
    let q = if wide { q.transpose() } else { q };
    q * gain
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed;

    /// Parameters drawn from N(0, 0.5²), larger than an orthogonal init's
    /// output layer so that every path carries signal.
    fn random_params<T: Real>(mlp: &Mlp, rng: &mut Rng) -> Vec<T> {
        (0..mlp.num_params()).map(|_| T::from_f64(0.5 * rng.sample::<f64, _>(StandardNormal))).collect()
    }

    fn random_vec<T: Real>(n: usize, rng: &mut Rng) -> Vec<T> {
        (0..n).map(|_| T::sample_standard_normal(rng)).collect()
    }

    /// The textbook per-sample forward pass, in f64, reading the documented layout.
    fn naive_forward(mlp: &Mlp, params: &[f64], x: &[f64]) -> Vec<f64> {
        let mut a = x.to_vec();
        for layer in 0..mlp.num_layers() {
            let (n_in, n_out) = (mlp.sizes()[layer], mlp.sizes()[layer + 1]);
            let (weights, bias) = mlp.layer_ranges(layer);
            let mut z = vec![0.0; n_out];
            for (j, zj) in z.iter_mut().enumerate() {
                *zj = params[bias.start + j];
                for (i, &ai) in a.iter().enumerate() {
                    *zj += params[weights.start + j * n_in + i] * ai;
                }
                if layer + 1 < mlp.num_layers() {
                    *zj = zj.tanh();
                }
            }
            a = z;
        }
        a
    }

    #[test]
    fn layout_counts_and_ranges() {
        let mlp = Mlp::new(&[7, 32, 32, 4]);
        assert_eq!(mlp.num_params(), 7 * 32 + 32 + 32 * 32 + 32 + 32 * 4 + 4);
        assert_eq!(mlp.layer_ranges(0), (0..224, 224..256));
        assert_eq!(mlp.layer_ranges(1), (256..1280, 1280..1312));
        assert_eq!(mlp.layer_ranges(2), (1312..1440, 1440..1444));
    }

    #[test]
    fn forward_matches_naive_reference() {
        let mut rng = seed::rng(3, &[]);
        for sizes in [&[5, 9, 6, 3][..], &[7, 32, 32, 1], &[7, 32, 32, 4], &[3, 64, 40, 33]] {
            let mlp = Mlp::new(sizes);
            let (n_in, n_out) = (mlp.input_dim(), mlp.output_dim());
            let params: Vec<f64> = random_params(&mlp, &mut rng);
            for batch in [23, 1000, 5000] {
                let input: Vec<f64> = random_vec(batch * n_in, &mut rng);
                for kernel in Kernel::available() {
                    let mut cache = MlpCache::with_kernel(kernel);
                    let out = mlp.forward(&params, &input, &mut cache).to_vec();
                    for b in 0..batch {
                        let want = naive_forward(&mlp, &params, &input[b * n_in..(b + 1) * n_in]);
                        for (o, w) in out[b * n_out..(b + 1) * n_out].iter().zip(&want) {
                            assert!((o - w).abs() < 1e-12, "{kernel} {sizes:?} sample {b}: {o} vs {w}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn batched_forward_equals_per_sample_forward_bitwise() {
        let mut rng = seed::rng(4, &[]);
        let mlp = Mlp::new(&[7, 32, 32, 4]);
        let params: Vec<f32> = random_params(&mlp, &mut rng);
        // 37 = 2 blocks of 16 + 1 of 4 + 1 single: every kernel path.
        let batch = 37;
        let input: Vec<f32> = random_vec(batch * 7, &mut rng);
        let mut cache = MlpCache::new();
        let batched = mlp.forward(&params, &input, &mut cache).to_vec();
        let mut single_cache = MlpCache::new();
        for b in 0..batch {
            let one = mlp.forward(&params, &input[b * 7..(b + 1) * 7], &mut single_cache);
            assert_eq!(one, &batched[b * 4..(b + 1) * 4], "sample {b}");
        }
    }

    /// Forward output and gradient of `L = Σ c ⊙ output` on `kernel`.
    fn pass<T: Real>(kernel: Kernel, mlp: &Mlp, params: &[T], input: &[T], c: &[T]) -> (Vec<T>, Vec<T>) {
        let mut cache = MlpCache::with_kernel(kernel);
        let out = mlp.forward(params, input, &mut cache).to_vec();
        let mut grad = vec![T::ZERO; mlp.num_params()];
        mlp.backward(params, &mut cache, c, &mut grad);
        (out, grad)
    }

    /// The tolerance every kernel path meets against the portable one, for
    /// outputs and gradients in `f32`: `|x − x_portable| ≤ KERNEL_TOL ·
    /// (1 + |x_portable|)`. The paths differ only in fused rounding (one
    /// rounding instead of two per product), a few `f32` ulps per value.
    const KERNEL_TOL: f32 = 1e-5;

    #[test]
    fn every_kernel_path_agrees_with_the_portable_one() {
        let mut rng = seed::rng(11, &[]);
        // The policy and value shapes (also with the widest observation),
        // and an odd shape that leaves every panel remainder.
        for sizes in [&[7, 32, 32, 4][..], &[42, 32, 32, 1], &[5, 9, 6, 3], &[3, 64, 40, 33]] {
            let mlp = Mlp::new(sizes);
            let params: Vec<f32> = random_params(&mlp, &mut rng);
            for batch in [32, 37, 1] {
                let input: Vec<f32> = random_vec(batch * mlp.input_dim(), &mut rng);
                let c: Vec<f32> = random_vec(batch * mlp.output_dim(), &mut rng);
                let (out0, grad0) = pass(Kernel::PORTABLE, &mlp, &params, &input, &c);
                let mut fused: Option<(Vec<f32>, Vec<f32>)> = None;
                for kernel in Kernel::available() {
                    let (out, grad) = pass(kernel, &mlp, &params, &input, &c);
                    for (what, x, x0) in [("output", &out, &out0), ("gradient", &grad, &grad0)] {
                        for (k, (a, b)) in x.iter().zip(x0.iter()).enumerate() {
                            assert!(
                                (a - b).abs() <= KERNEL_TOL * (1.0 + b.abs()),
                                "{kernel} {sizes:?} batch {batch} {what} {k}: {a} vs portable {b}"
                            );
                        }
                    }
                    // Fused paths give the same bits as each other.
                    if kernel.fused() {
                        match &fused {
                            Some(f) => assert_eq!((&out, &grad), (&f.0, &f.1), "{kernel} {sizes:?} batch {batch}"),
                            None => fused = Some((out, grad)),
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn vector_kernels_equal_the_generic_fused_code_bitwise() {
        // The explicit-vector f32 code against the generic code with the same
        // fusion: the order of every sum is the same, so are the bits.
        let mut rng = seed::rng(12, &[]);
        for sizes in [&[7, 32, 32, 4][..], &[3, 64, 40, 33]] {
            let mlp = Mlp::new(sizes);
            let params: Vec<f32> = random_params(&mlp, &mut rng);
            let input: Vec<f32> = random_vec(37 * mlp.input_dim(), &mut rng);
            let c: Vec<f32> = random_vec(37 * mlp.output_dim(), &mut rng);
            let generic = {
                let mut cache = MlpCache::with_kernel(Kernel::PORTABLE);
                ForwardOp { mlp: &mlp, params: &params, input: &input, cache: &mut cache }
                    .run::<pulp::Scalar>(Lanes::Fused);
                let mut grad = vec![0.0; mlp.num_params()];
                BackwardOp {
                    mlp: &mlp,
                    params: &params,
                    cache: &mut cache,
                    d_output: &c,
                    grad: &mut grad,
                    d_input: None,
                }
                .run::<pulp::Scalar>(Lanes::Fused);
                (cache.output().to_vec(), grad)
            };
            for kernel in Kernel::available().into_iter().filter(|k| k.fused()) {
                assert_eq!(pass(kernel, &mlp, &params, &input, &c), generic, "{kernel} {sizes:?}");
            }
        }
    }

    #[test]
    fn backward_matches_finite_differences_on_every_kernel_path() {
        for kernel in Kernel::available() {
            backward_matches_finite_differences_and_accumulates(kernel);
        }
    }

    fn backward_matches_finite_differences_and_accumulates(kernel: Kernel) {
        let mut rng = seed::rng(5, &[]);
        let mlp = Mlp::new(&[5, 9, 6, 3]);
        let mut params: Vec<f64> = random_params(&mlp, &mut rng);
        let batch = 21;
        let input: Vec<f64> = random_vec(batch * 5, &mut rng);
        // L = Σ c ⊙ output, so dL/d(output) = c.
        let c: Vec<f64> = random_vec(batch * 3, &mut rng);
        let loss = |p: &[f64], cache: &mut MlpCache<f64>| -> f64 {
            mlp.forward(p, &input, cache).iter().zip(&c).map(|(o, c)| o * c).sum()
        };
        let mut cache = MlpCache::with_kernel(kernel);
        let mut grad = vec![0.0; mlp.num_params()];
        mlp.forward(&params, &input, &mut cache);
        mlp.backward(&params, &mut cache, &c, &mut grad);
        let h = 1e-6;
        for k in 0..params.len() {
            let p0 = params[k];
            params[k] = p0 + h;
            let up = loss(&params, &mut cache);
            params[k] = p0 - h;
            let down = loss(&params, &mut cache);
            params[k] = p0;
            let fd = (up - down) / (2.0 * h);
            let err = (fd - grad[k]).abs();
            assert!(err <= 1e-7 * (fd.abs() + grad[k].abs()) + 1e-9, "{kernel} param {k}: {fd} vs {}", grad[k]);
        }
        // A second backward adds the same gradient again.
        let once = grad.clone();
        mlp.forward(&params, &input, &mut cache);
        mlp.backward(&params, &mut cache, &c, &mut grad);
        for (g2, g1) in grad.iter().zip(&once) {
            assert!((g2 - 2.0 * g1).abs() <= 1e-12 * g1.abs().max(1.0));
        }
    }

    #[test]
    fn the_input_gradient_matches_finite_differences() {
        let mut rng = seed::rng(13, &[]);
        let mlp = Mlp::new(&[6, 9, 4]);
        let params: Vec<f64> = random_params(&mlp, &mut rng);
        let batch = 5;
        let mut input: Vec<f64> = random_vec(batch * 6, &mut rng);
        let c: Vec<f64> = random_vec(batch * 4, &mut rng);
        for kernel in Kernel::available() {
            let mut cache = MlpCache::with_kernel(kernel);
            let (mut grad, mut d_input) = (vec![0.0; mlp.num_params()], vec![0.0; batch * 6]);
            mlp.forward(&params, &input, &mut cache);
            mlp.backward_to_input(&params, &mut cache, &c, &mut grad, &mut d_input);
            // The parameter gradient is backward's, bit for bit.
            let mut plain = vec![0.0; mlp.num_params()];
            mlp.forward(&params, &input, &mut cache);
            mlp.backward(&params, &mut cache, &c, &mut plain);
            assert_eq!(grad, plain);
            for k in 0..input.len() {
                let x0 = input[k];
                let mut loss = |x: f64, cache: &mut MlpCache<f64>| {
                    input[k] = x;
                    let l: f64 = mlp.forward(&params, &input, cache).iter().zip(&c).map(|(o, c)| o * c).sum();
                    input[k] = x0;
                    l
                };
                let fd = (loss(x0 + 1e-6, &mut cache) - loss(x0 - 1e-6, &mut cache)) / 2e-6;
                assert!(
                    (fd - d_input[k]).abs() <= 1e-7 * fd.abs() + 1e-9,
                    "{kernel} input {k}: {fd} vs {}",
                    d_input[k]
                );
            }
        }
    }

    #[test]
    fn warmed_up_cache_reuses_its_buffers() {
        let mut rng = seed::rng(6, &[]);
        let mlp = Mlp::new(&[7, 32, 32, 4]);
        let params: Vec<f32> = random_params(&mlp, &mut rng);
        let input: Vec<f32> = random_vec(64 * 7, &mut rng);
        let mut cache = MlpCache::new();
        let mut grad = vec![0.0; mlp.num_params()];
        let d_out = vec![1.0; 64 * 4];
        mlp.forward(&params, &input, &mut cache);
        mlp.backward(&params, &mut cache, &d_out, &mut grad);
        let pointers = |c: &MlpCache<f32>| {
            let mut p: Vec<*const f32> = c.acts.iter().map(|a| a.as_ptr()).collect();
            p.extend([c.weights_t.as_ptr(), c.delta.as_ptr(), c.delta_below.as_ptr(), c.grad_t.as_ptr()]);
            p.sort();
            p
        };
        let before = pointers(&cache);
        // The same and a smaller batch fit in the existing buffers.
        for batch in [64, 16] {
            mlp.forward(&params, &input[..batch * 7], &mut cache);
            mlp.backward(&params, &mut cache, &d_out[..batch * 4], &mut grad);
            assert_eq!(pointers(&cache), before, "batch {batch} reallocated");
        }
    }

    #[test]
    fn orthogonal_init_has_orthonormal_rows_or_columns_and_zero_bias() {
        let mlp = Mlp::new(&[7, 32, 32, 4]);
        let gains = [2f64.sqrt(), 2f64.sqrt(), 0.01];
        let params: Vec<f32> = mlp.init_orthogonal(&gains, &mut seed::rng(7, &[]));
        for (layer, &gain) in gains.iter().enumerate() {
            let (n_in, n_out) = (mlp.sizes()[layer], mlp.sizes()[layer + 1]);
            let (weights, bias) = mlp.layer_ranges(layer);
            let w = DMatrix::from_row_slice(n_out, n_in, &params[weights]).map(f64::from);
            let gram = if n_out >= n_in { w.transpose() * &w } else { &w * w.transpose() };
            let identity = DMatrix::<f64>::identity(gram.nrows(), gram.ncols()) * (gain * gain);
            let err = (gram - identity).abs().max();
            assert!(err < 1e-6 * gain * gain, "layer {layer}: max |gram - gain² I| = {err}");
            assert!(params[bias].iter().all(|&b| b == 0.0), "layer {layer} bias not zero");
        }
    }

    #[test]
    fn orthogonal_init_is_determined_by_the_seed() {
        let mlp = Mlp::new(&[7, 32, 32, 1]);
        let gains = [2f64.sqrt(), 2f64.sqrt(), 1.0];
        let a: Vec<f32> = mlp.init_orthogonal(&gains, &mut seed::rng(8, &[1]));
        let b: Vec<f32> = mlp.init_orthogonal(&gains, &mut seed::rng(8, &[1]));
        let c: Vec<f32> = mlp.init_orthogonal(&gains, &mut seed::rng(8, &[2]));
        assert_eq!(a, b);
        assert_ne!(a, c);
        let (weights, _) = mlp.layer_ranges(0);
        assert!(a[weights.clone()].iter().zip(&c[weights]).all(|(x, y)| x != y));
    }
}
