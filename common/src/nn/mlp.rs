//! A multi-layer perceptron with tanh hidden layers and a linear output,
//! over one flat parameter slice, with a batched forward and backward pass.
//!
//! Internally activations are stored **feature-major** (`[feature][sample]`):
//! then the inner loops of both passes run along the batch, with one weight
//! broadcast against a contiguous row of samples, which the compiler turns
//! into SIMD without reassociating any sum. Each output element is computed
//! as `b[j] + W[j][0]·x[0] + W[j][1]·x[1] + …` in that order whatever the
//! batch size, so a batched forward equals a per-sample forward bit for bit.
//! The public interface is sample-major, like the rest of the crate; the
//! transposes at the edges cost `B × (in + out)` copies.

use std::ops::Range;

use nalgebra::DMatrix;
use rand::RngExt;
use rand_distr::StandardNormal;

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
/// the backward pass's scratch. Buffers grow to the largest batch seen and
/// are then reused, so a warmed-up cache makes no allocation.
#[derive(Clone, Debug, Default)]
pub struct MlpCache<T> {
    /// Batch size of the last forward pass.
    batch: usize,
    /// `acts[0]` is the input, `acts[l + 1]` the output of layer `l` (after
    /// tanh for hidden layers, linear for the last), each `[feature][sample]`.
    acts: Vec<Vec<T>>,
    /// The network output of the last forward pass, sample-major.
    output: Vec<T>,
    /// dL/d(pre-activation) of the layer being back-propagated, `[unit][sample]`.
    delta: Vec<T>,
    /// The same for the layer below, written while `delta` is read.
    delta_below: Vec<T>,
}

impl<T: Real> MlpCache<T> {
    /// An empty cache; the first forward pass sizes it.
    pub fn new() -> Self {
        MlpCache { batch: 0, acts: Vec::new(), output: Vec::new(), delta: Vec::new(), delta_below: Vec::new() }
    }

    /// Batch size of the last forward pass (0 before the first).
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The network output of the last forward pass, sample-major
    /// (`batch × output width`).
    pub fn output(&self) -> &[T] {
        &self.output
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
    /// what [`Mlp::backward`] needs.
    ///
    /// # Panics
    /// If `params` has the wrong length or `input.len()` is not a multiple of
    /// the input width.
    pub fn forward<'c, T: Real>(&self, params: &[T], input: &[T], cache: &'c mut MlpCache<T>) -> &'c [T] {
        assert_eq!(params.len(), self.num_params(), "MLP parameter length");
        let n_in = self.input_dim();
        assert_eq!(input.len() % n_in, 0, "input length {} is not a multiple of {n_in}", input.len());
        let batch = input.len() / n_in;
        let layers = self.num_layers();

        cache.batch = batch;
        cache.acts.resize_with(layers + 1, Vec::new);
        for (act, &width) in cache.acts.iter_mut().zip(&self.sizes) {
            act.resize(width * batch, T::ZERO);
        }
        transpose(input, batch, n_in, &mut cache.acts[0]);

        for layer in 0..layers {
            let (weights, bias) = self.layer_ranges(layer);
            let (n_in, n_out) = (self.sizes[layer], self.sizes[layer + 1]);
            let (below, above) = cache.acts.split_at_mut(layer + 1);
            let (x, y) = (&below[layer], &mut above[0]);
            let hidden = layer + 1 < layers;
            for j in 0..n_out {
                let w_row = &params[weights.start + j * n_in..weights.start + (j + 1) * n_in];
                let y_row = &mut y[j * batch..(j + 1) * batch];
                forward_row(w_row, params[bias.start + j], x, batch, y_row);
                if hidden {
                    for v in y_row.iter_mut() {
                        *v = v.tanh();
                    }
                }
            }
        }

        let n_out = self.output_dim();
        cache.output.resize(batch * n_out, T::ZERO);
        transpose(&cache.acts[layers], n_out, batch, &mut cache.output);
        &cache.output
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
        let layers = self.num_layers();
        assert_eq!(cache.acts.len(), layers + 1, "backward needs a forward pass of this MLP first");
        assert_eq!(d_output.len(), batch * self.output_dim(), "d_output length for batch {batch}");

        let MlpCache { acts, delta, delta_below, .. } = cache;
        delta.resize(batch * self.output_dim(), T::ZERO);
        transpose(d_output, batch, self.output_dim(), delta);

        for layer in (0..layers).rev() {
            let (weights, bias) = self.layer_ranges(layer);
            let (n_in, n_out) = (self.sizes[layer], self.sizes[layer + 1]);
            let x = &acts[layer];
            for j in 0..n_out {
                let d_row = &delta[j * batch..(j + 1) * batch];
                grad[bias.start + j] += sum(d_row);
                let g_row = &mut grad[weights.start + j * n_in..weights.start + (j + 1) * n_in];
                for (i, g) in g_row.iter_mut().enumerate() {
                    *g += dot(d_row, &x[i * batch..(i + 1) * batch]);
                }
            }
            if layer > 0 {
                // The input of this layer is the tanh output of the one below.
                delta_below.resize(n_in * batch, T::ZERO);
                let w = &params[weights];
                for i in 0..n_in {
                    let y_row = &x[i * batch..(i + 1) * batch];
                    let out_row = &mut delta_below[i * batch..(i + 1) * batch];
                    backward_row(w, n_in, n_out, i, delta, batch, y_row, out_row);
                }
                std::mem::swap(delta, delta_below);
            }
        }
    }
}

/// A `rows × cols` matrix with orthonormal rows or columns (whichever are
/// fewer) times `gain`; see [`Mlp::init_orthogonal`].
fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Rng) -> DMatrix<f64> {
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

/// Writes the `rows × cols` row-major matrix `src` transposed into `dst`.
fn transpose<T: Real>(src: &[T], rows: usize, cols: usize, dst: &mut [T]) {
    debug_assert_eq!(src.len(), rows * cols);
    debug_assert_eq!(dst.len(), rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            dst[c * rows + r] = src[r * cols + c];
        }
    }
}

/// `y_row[k] = bias + Σ_i w_row[i] · x[i][k]` for every sample `k`, in
/// blocks of 16, then 4, then single samples (all with the same order of
/// additions, so the block size never changes a result).
fn forward_row<T: Real>(w_row: &[T], bias: T, x: &[T], batch: usize, y_row: &mut [T]) {
    let k = forward_blocks::<T, 16>(w_row, bias, x, batch, y_row, 0);
    let k = forward_blocks::<T, 4>(w_row, bias, x, batch, y_row, k);
    forward_blocks::<T, 1>(w_row, bias, x, batch, y_row, k);
}

/// Blocks of `N` samples of [`forward_row`] from sample `k`; returns the
/// first sample not done.
#[inline(always)]
fn forward_blocks<T: Real, const N: usize>(
    w_row: &[T],
    bias: T,
    x: &[T],
    batch: usize,
    y_row: &mut [T],
    mut k: usize,
) -> usize {
    while k + N <= batch {
        // `N` independent accumulators stay in registers across the inputs.
        let mut acc = [bias; N];
        for (i, &w) in w_row.iter().enumerate() {
            let xs = block::<T, N>(x, i * batch + k);
            for (a, &xv) in acc.iter_mut().zip(xs) {
                *a += w * xv;
            }
        }
        y_row[k..k + N].copy_from_slice(&acc);
        k += N;
    }
    k
}

/// `out_row[k] = (Σ_j W[j][i] · δ[j][k]) · (1 − y_row[k]²)`: row `i` of the
/// next δ, for every sample, in blocks as in [`forward_row`].
#[allow(clippy::too_many_arguments)] // The arguments are one matrix-vector kernel's operands.
fn backward_row<T: Real>(
    w: &[T],
    n_in: usize,
    n_out: usize,
    i: usize,
    delta: &[T],
    batch: usize,
    y_row: &[T],
    out_row: &mut [T],
) {
    let k = backward_blocks::<T, 16>(w, n_in, n_out, i, delta, batch, y_row, out_row, 0);
    let k = backward_blocks::<T, 4>(w, n_in, n_out, i, delta, batch, y_row, out_row, k);
    backward_blocks::<T, 1>(w, n_in, n_out, i, delta, batch, y_row, out_row, k);
}

/// Blocks of `N` samples of [`backward_row`] from sample `k`; returns the
/// first sample not done.
#[allow(clippy::too_many_arguments)] // As `backward_row`, plus the block start.
#[inline(always)]
fn backward_blocks<T: Real, const N: usize>(
    w: &[T],
    n_in: usize,
    n_out: usize,
    i: usize,
    delta: &[T],
    batch: usize,
    y_row: &[T],
    out_row: &mut [T],
    mut k: usize,
) -> usize {
    while k + N <= batch {
        let mut acc = [T::ZERO; N];
        for j in 0..n_out {
            let w_ji = w[j * n_in + i];
            let ds = block::<T, N>(delta, j * batch + k);
            for (a, &d) in acc.iter_mut().zip(ds) {
                *a += w_ji * d;
            }
        }
        let ys = block::<T, N>(y_row, k);
        for ((o, a), &y) in out_row[k..k + N].iter_mut().zip(acc).zip(ys) {
            *o = a * (T::ONE - y * y);
        }
        k += N;
    }
    k
}

/// The `N` values of `v` from `start` as an array reference.
#[inline(always)]
fn block<T, const N: usize>(v: &[T], start: usize) -> &[T; N] {
    v[start..].first_chunk::<N>().expect("callers only ask for blocks inside the row")
}

/// Number of partial sums in [`dot`] and [`sum`]: enough independent chains
/// to fill two SSE registers.
const LANES: usize = 8;

/// `Σ_k a[k] · b[k]` with [`LANES`] interleaved partial sums (a fixed order
/// for a given length, so results are deterministic) that vectorise.
#[inline]
fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [T::ZERO; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (xa, xb) in ca.zip(cb) {
        for ((s, &x), &y) in acc.iter_mut().zip(xa).zip(xb) {
            *s += x * y;
        }
    }
    let mut total = reduce(acc);
    for (&x, &y) in ra.iter().zip(rb) {
        total += x * y;
    }
    total
}

/// `Σ_k a[k]`, in the manner of [`dot`].
#[inline]
fn sum<T: Real>(a: &[T]) -> T {
    let mut acc = [T::ZERO; LANES];
    let chunks = a.chunks_exact(LANES);
    let rest = chunks.remainder();
    for xa in chunks {
        for (s, &x) in acc.iter_mut().zip(xa) {
            *s += x;
        }
    }
    let mut total = reduce(acc);
    for &x in rest {
        total += x;
    }
    total
}

/// Pairwise sum of the partial sums.
#[inline(always)]
fn reduce<T: Real>(acc: [T; LANES]) -> T {
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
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
        let mlp = Mlp::new(&[5, 9, 6, 3]);
        let params: Vec<f64> = random_params(&mlp, &mut rng);
        let batch = 23;
        let input: Vec<f64> = random_vec(batch * 5, &mut rng);
        let mut cache = MlpCache::new();
        let out = mlp.forward(&params, &input, &mut cache).to_vec();
        for b in 0..batch {
            let want = naive_forward(&mlp, &params, &input[b * 5..(b + 1) * 5]);
            for (o, w) in out[b * 3..(b + 1) * 3].iter().zip(&want) {
                assert!((o - w).abs() < 1e-12, "sample {b}: {o} vs {w}");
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

    #[test]
    fn backward_matches_finite_differences_and_accumulates() {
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
        let mut cache = MlpCache::new();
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
            assert!((fd - grad[k]).abs() <= 1e-7 * (fd.abs() + grad[k].abs()) + 1e-9, "param {k}: {fd} vs {}", grad[k]);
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
            p.extend([c.output.as_ptr(), c.delta.as_ptr(), c.delta_below.as_ptr()]);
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
