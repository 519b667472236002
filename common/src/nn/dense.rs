//! The register-blocked dense kernels every layer runs on, apart from the
//! layers themselves (`mlp`, `gru`), which never see a register block.
//!
//! Activations are **sample-major** (`[sample][feature]`), and each kernel
//! runs along the features of a block of samples:
//!
//! - [`Rows`]: `out[k][:] = epilogue(init + Σ_r a[k][r] · M[r][:])` (a
//!   layer's forward pass with `M = Wᵀ`, and the backward pass's
//!   `δ' = (Wᵀ δ) ⊙ (1 − y²)` with `M = W`);
//! - [`outer`]: `S[r][:] = Σ_k a[k][r] · c[k][:]` (a weight gradient
//!   `δ xᵀ`, laid out along whichever of the layer's two widths is larger);
//! - [`column_sums`]: `s[:] = Σ_k δ[k][:]` (a bias gradient).
//!
//! Each output element is accumulated in one fixed order whatever the batch
//! size, block shape or vector width: the forward pass as
//! `b[j] + W[j][0]·x[0] + W[j][1]·x[1] + …`, the backward pass's sums over
//! the batch from the first sample to the last. So a batched pass equals a
//! per-sample pass bit for bit, and the kernel paths of [`super::Kernel`]
//! differ only in whether each `a·b + c` is fused. A kernel is called from
//! inside a [`super::kernel::KernelOp`], with that operation's [`Lanes`].

use super::kernel::Lanes;
use super::real::Real;

/// Writes the `rows × cols` row-major matrix `src` transposed into `dst`.
pub(super) fn transpose<T: Real>(src: &[T], rows: usize, cols: usize, dst: &mut [T]) {
    debug_assert_eq!(src.len(), rows * cols);
    debug_assert_eq!(dst.len(), rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            dst[c * rows + r] = src[r * cols + c];
        }
    }
}

/// `a · b + c`, fused into one rounding if `FMA`.
#[inline(always)]
fn madd<T: Real, const FMA: bool>(a: T, b: T, c: T) -> T {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Epilogue of [`Rows`]: store the sums as they are.
pub(super) const EPI_NONE: u8 = 0;
/// Epilogue of [`Rows`]: store `tanh` of the sums.
pub(super) const EPI_TANH: u8 = 1;
/// Epilogue of [`Rows`]: store the sums times `1 − y²` for the matching `y`.
pub(super) const EPI_TANH_SLOPE: u8 = 2;

/// `out[k][c] = epilogue(init[c] + Σ_r a[k][r] · mat[r][c])` for every sample
/// `k` of the sample-major `a` (`B × m`) and column `c` of the row-major
/// `mat` (`m × n`), the sum taken in the order of `r`.
pub(super) struct Rows<'a, T> {
    /// The left operand, sample-major `B × m`.
    pub(super) a: &'a [T],
    /// Its width.
    pub(super) m: usize,
    /// The right operand, row-major `m × n`.
    pub(super) mat: &'a [T],
    /// Its width, that of the output.
    pub(super) n: usize,
    /// Initial values of the sums (a bias), zero if `None`.
    pub(super) init: Option<&'a [T]>,
}

impl<T: Real> Rows<'_, T> {
    /// Runs the product with epilogue `EPI` (`y` is read by
    /// [`EPI_TANH_SLOPE`] only) the way `lanes` says: column panels of 32
    /// in `f32` vectors where it can, then generic panels of 32, 8, 4 and 1.
    #[inline(always)]
    pub(super) fn run<S: pulp::Simd, const EPI: u8>(&self, lanes: Lanes<S>, y: &[T], out: &mut [T]) {
        let batch = self.a.len() / self.m;
        debug_assert_eq!(out.len(), batch * self.n);
        let mut c0 = 0;
        if let Lanes::Simd(simd) = lanes {
            c0 = self.simd_panels(simd, batch, out);
        }
        if lanes.fused() {
            self.generic::<true>(c0, batch, out);
        } else {
            self.generic::<false>(c0, batch, out);
        }
        epilogue::<T, EPI>(self.n, batch, y, out);
    }

    /// Generic panels of 32, 8, 4 and 1 columns from column `c0`.
    #[inline(always)]
    fn generic<const FMA: bool>(&self, mut c0: usize, batch: usize, out: &mut [T]) {
        while c0 + 32 <= self.n {
            self.panel::<FMA, 32, 2>(c0, batch, out);
            c0 += 32;
        }
        while c0 + 8 <= self.n {
            self.panel::<FMA, 8, 8>(c0, batch, out);
            c0 += 8;
        }
        while c0 + 4 <= self.n {
            self.panel::<FMA, 4, 8>(c0, batch, out);
            c0 += 4;
        }
        while c0 < self.n {
            self.panel::<FMA, 1, 8>(c0, batch, out);
            c0 += 1;
        }
    }

    /// The panels of 32 columns in `f32` vectors of `S`, if `T` is `f32`;
    /// returns the first column not done.
    #[inline(always)]
    fn simd_panels<S: pulp::Simd>(&self, simd: S, batch: usize, out: &mut [T]) -> usize {
        let (Some(a), Some(mat), Some(out)) = (T::as_f32(self.a), T::as_f32(self.mat), T::as_f32_mut(out)) else {
            return 0;
        };
        let init = self.init.map(T::as_f32);
        let init = match init {
            Some(None) => return 0,
            Some(Some(b)) => Some(b),
            None => None,
        };
        let panels = self.n / 32;
        for p in 0..panels {
            simd_rows_panel(simd, a, self.m, mat, self.n, init, p * 32, batch, out);
        }
        panels * 32
    }

    /// Columns `c0..c0 + N` of every sample, `K` samples at a time.
    #[inline(always)]
    fn panel<const FMA: bool, const N: usize, const K: usize>(&self, c0: usize, batch: usize, out: &mut [T]) {
        let mut k = 0;
        while k + K <= batch {
            self.block::<FMA, N, K>(c0, k, out);
            k += K;
        }
        while k < batch {
            self.block::<FMA, N, 1>(c0, k, out);
            k += 1;
        }
    }

    /// Columns `c0..c0 + N` of samples `k0..k0 + K`, the `N × K` sums held in
    /// registers across the `m` terms.
    #[inline(always)]
    fn block<const FMA: bool, const N: usize, const K: usize>(&self, c0: usize, k0: usize, out: &mut [T]) {
        let (m, n) = (self.m, self.n);
        let mut acc = [[T::ZERO; N]; K];
        if let Some(init) = self.init {
            acc.fill(*chunk::<T, N>(init, c0));
        }
        let a_rows: [&[T]; K] = std::array::from_fn(|kk| &self.a[(k0 + kk) * m..(k0 + kk + 1) * m]);
        for r in 0..m {
            let row = chunk::<T, N>(self.mat, r * n + c0);
            for (acc, a_row) in acc.iter_mut().zip(&a_rows) {
                let av = a_row[r];
                for (s, &w) in acc.iter_mut().zip(row) {
                    *s = madd::<T, FMA>(av, w, *s);
                }
            }
        }
        for (kk, acc) in acc.iter().enumerate() {
            *chunk_mut::<T, N>(out, (k0 + kk) * n + c0) = *acc;
        }
    }
}

/// The epilogue `EPI` of [`Rows`] over its output `out` (`B × n`), in place.
#[inline(always)]
fn epilogue<T: Real, const EPI: u8>(n: usize, batch: usize, y: &[T], out: &mut [T]) {
    match EPI {
        EPI_TANH => {
            for o in out.iter_mut() {
                *o = o.tanh();
            }
        }
        EPI_TANH_SLOPE => {
            debug_assert_eq!(y.len(), batch * n);
            for (o, &y) in out.iter_mut().zip(y) {
                *o *= T::ONE - y * y;
            }
        }
        _ => {}
    }
}

/// Number of `f32` vectors of `S` in a panel of 32 columns.
#[inline(always)]
fn vectors_per_panel<S: pulp::Simd>() -> usize {
    32 / S::F32_LANES
}

/// Samples (for [`simd_rows_panel`]) or rows (for [`simd_outer_panel`]) a
/// register block of `S` vectors spans: 8 accumulators in all.
#[inline(always)]
fn block_depth<S: pulp::Simd>() -> usize {
    (8 / vectors_per_panel::<S>()).clamp(1, MAX_DEPTH)
}

/// The largest [`block_depth`].
const MAX_DEPTH: usize = 8;

/// Columns `c0..c0 + 32` of [`Rows`] for `f32` in vectors of `S`: the same
/// sums in the same order as the generic fused code, so the same bits.
#[allow(clippy::too_many_arguments)] // The operands of one matrix kernel.
#[inline(always)]
fn simd_rows_panel<S: pulp::Simd>(
    simd: S,
    a: &[f32],
    m: usize,
    mat: &[f32],
    n: usize,
    init: Option<&[f32]>,
    c0: usize,
    batch: usize,
    out: &mut [f32],
) {
    let nv = vectors_per_panel::<S>();
    let depth = block_depth::<S>();
    let zero = simd.splat_f32s(0.0);
    let mut start = [zero; 32];
    if let Some(init) = init {
        let (v, _) = S::as_simd_f32s(&init[c0..c0 + 32]);
        start[..nv].copy_from_slice(v);
    }
    let mut k0 = 0;
    while k0 < batch {
        // Full blocks, then single samples: constant depths, so the
        // accumulators stay in registers.
        let kb = if k0 + depth <= batch { depth } else { 1 };
        let rows = SimdRows { simd, a, m, mat, n, c0, nv };
        if kb == depth {
            rows.block(&start, k0, depth, out);
        } else {
            rows.block(&start, k0, 1, out);
        }
        k0 += kb;
    }
}

/// The operands of [`simd_rows_panel`].
struct SimdRows<'a, S> {
    simd: S,
    a: &'a [f32],
    m: usize,
    mat: &'a [f32],
    n: usize,
    c0: usize,
    nv: usize,
}

impl<S: pulp::Simd> SimdRows<'_, S> {
    /// Samples `k0..k0 + kb` of the panel.
    #[inline(always)]
    fn block(&self, start: &[S::f32s; 32], k0: usize, kb: usize, out: &mut [f32]) {
        let SimdRows { simd, a, m, mat, n, c0, nv } = *self;
        let mut acc = [*start; MAX_DEPTH];
        for r in 0..m {
            let (row, _) = S::as_simd_f32s(&mat[r * n + c0..r * n + c0 + 32]);
            for (kk, acc) in acc[..kb].iter_mut().enumerate() {
                let av = simd.splat_f32s(a[(k0 + kk) * m + r]);
                for (s, &w) in acc[..nv].iter_mut().zip(row) {
                    *s = simd.mul_add_f32s(av, w, *s);
                }
            }
        }
        for (kk, acc) in acc[..kb].iter().enumerate() {
            let o = (k0 + kk) * n + c0;
            let (o, _) = S::as_mut_simd_f32s(&mut out[o..o + 32]);
            o.copy_from_slice(&acc[..nv]);
        }
    }
}

/// `S[r][c] = Σ_k a[k][r] · c[k][c]` over the `batch` samples of the
/// sample-major `a` (`B × m`) and `c` (`B × n`), summed from the first sample
/// to the last; `out` (`m × n`, row-major) gets `S` added if `ADD`,
/// otherwise overwritten with it. Column panels of 32 in `f32` vectors where
/// `lanes` has them, then generic panels of 32, 8, 4 and 1.
#[allow(clippy::too_many_arguments)] // The operands of one matrix kernel.
#[inline(always)]
pub(super) fn outer<T: Real, S: pulp::Simd, const ADD: bool>(
    lanes: Lanes<S>,
    a: &[T],
    m: usize,
    c: &[T],
    n: usize,
    batch: usize,
    out: &mut [T],
) {
    debug_assert_eq!(out.len(), m * n);
    let mut c0 = 0;
    if let Lanes::Simd(simd) = lanes
        && let (Some(a), Some(c), Some(out)) = (T::as_f32(a), T::as_f32(c), T::as_f32_mut(out))
    {
        while c0 + 32 <= n {
            simd_outer_panel::<S, ADD>(simd, a, m, c, n, batch, c0, out);
            c0 += 32;
        }
    }
    if lanes.fused() {
        outer_generic::<T, true, ADD>(a, m, c, n, batch, c0, out);
    } else {
        outer_generic::<T, false, ADD>(a, m, c, n, batch, c0, out);
    }
}

/// Generic panels of [`outer`] from column `c0`.
#[allow(clippy::too_many_arguments)] // The operands of one matrix kernel.
#[inline(always)]
fn outer_generic<T: Real, const FMA: bool, const ADD: bool>(
    a: &[T],
    m: usize,
    c: &[T],
    n: usize,
    batch: usize,
    mut c0: usize,
    out: &mut [T],
) {
    while c0 + 32 <= n {
        outer_panel::<T, FMA, ADD, 32, 2>(a, m, c, n, batch, c0, out);
        c0 += 32;
    }
    while c0 + 8 <= n {
        outer_panel::<T, FMA, ADD, 8, 4>(a, m, c, n, batch, c0, out);
        c0 += 8;
    }
    while c0 + 4 <= n {
        outer_panel::<T, FMA, ADD, 4, 4>(a, m, c, n, batch, c0, out);
        c0 += 4;
    }
    while c0 < n {
        outer_panel::<T, FMA, ADD, 1, 8>(a, m, c, n, batch, c0, out);
        c0 += 1;
    }
}

/// Columns `c0..c0 + 32` of [`outer`] for `f32` in vectors of `S`, in the
/// generic fused code's order.
#[allow(clippy::too_many_arguments)] // The operands of one matrix kernel.
#[inline(always)]
fn simd_outer_panel<S: pulp::Simd, const ADD: bool>(
    simd: S,
    a: &[f32],
    m: usize,
    c: &[f32],
    n: usize,
    batch: usize,
    c0: usize,
    out: &mut [f32],
) {
    let nv = vectors_per_panel::<S>();
    let depth = block_depth::<S>();
    let mut r0 = 0;
    while r0 < m {
        let rb = if r0 + depth <= m { depth } else { 1 };
        if rb == depth {
            simd_outer_block::<S, ADD>(simd, a, m, c, n, batch, c0, r0, rb, nv, out);
        } else {
            simd_outer_block::<S, ADD>(simd, a, m, c, n, batch, c0, r0, 1, nv, out);
        }
        r0 += rb;
    }
}

/// Rows `r0..r0 + rb` of [`simd_outer_panel`].
#[allow(clippy::too_many_arguments)] // The operands of one matrix kernel.
#[inline(always)]
fn simd_outer_block<S: pulp::Simd, const ADD: bool>(
    simd: S,
    a: &[f32],
    m: usize,
    c: &[f32],
    n: usize,
    batch: usize,
    c0: usize,
    r0: usize,
    rb: usize,
    nv: usize,
    out: &mut [f32],
) {
    let zero = simd.splat_f32s(0.0);
    let mut acc = [[zero; 32]; MAX_DEPTH];
    for k in 0..batch {
        let (row, _) = S::as_simd_f32s(&c[k * n + c0..k * n + c0 + 32]);
        for (rr, acc) in acc[..rb].iter_mut().enumerate() {
            let av = simd.splat_f32s(a[k * m + r0 + rr]);
            for (s, &cv) in acc[..nv].iter_mut().zip(row) {
                *s = simd.mul_add_f32s(av, cv, *s);
            }
        }
    }
    for (rr, acc) in acc[..rb].iter().enumerate() {
        let o = (r0 + rr) * n + c0;
        let (o, _) = S::as_mut_simd_f32s(&mut out[o..o + 32]);
        for (o, &s) in o.iter_mut().zip(&acc[..nv]) {
            *o = if ADD { simd.add_f32s(*o, s) } else { s };
        }
    }
}

/// Columns `c0..c0 + N` of [`outer`]'s `S`, `R` rows at a time.
#[inline(always)]
fn outer_panel<T: Real, const FMA: bool, const ADD: bool, const N: usize, const R: usize>(
    a: &[T],
    m: usize,
    c: &[T],
    n: usize,
    batch: usize,
    c0: usize,
    out: &mut [T],
) {
    let mut r = 0;
    while r + R <= m {
        outer_block::<T, FMA, ADD, N, R>(a, m, c, n, batch, c0, r, out);
        r += R;
    }
    while r < m {
        outer_block::<T, FMA, ADD, N, 1>(a, m, c, n, batch, c0, r, out);
        r += 1;
    }
}

/// Rows `r0..r0 + R`, columns `c0..c0 + N` of [`outer`]'s `S`, held in
/// registers across the batch.
#[allow(clippy::too_many_arguments)] // The operands of one matrix kernel.
#[inline(always)]
fn outer_block<T: Real, const FMA: bool, const ADD: bool, const N: usize, const R: usize>(
    a: &[T],
    m: usize,
    c: &[T],
    n: usize,
    batch: usize,
    c0: usize,
    r0: usize,
    out: &mut [T],
) {
    let mut acc = [[T::ZERO; N]; R];
    for k in 0..batch {
        let row = chunk::<T, N>(c, k * n + c0);
        let a_k = chunk::<T, R>(a, k * m + r0);
        for (acc, &av) in acc.iter_mut().zip(a_k) {
            for (s, &cv) in acc.iter_mut().zip(row) {
                *s = madd::<T, FMA>(av, cv, *s);
            }
        }
    }
    for (rr, acc) in acc.iter().enumerate() {
        let o = chunk_mut::<T, N>(out, (r0 + rr) * n + c0);
        for (o, &s) in o.iter_mut().zip(acc) {
            *o = if ADD { *o + s } else { s };
        }
    }
}

/// `sums[c] += Σ_k d[k][c]` over the `batch` samples of the sample-major
/// `d` (`B × n`), summed from the first sample to the last.
#[inline(always)]
pub(super) fn column_sums<T: Real>(d: &[T], n: usize, batch: usize, sums: &mut [T]) {
    debug_assert_eq!(sums.len(), n);
    let mut c0 = 0;
    while c0 + 8 <= n {
        column_sums_panel::<T, 8>(d, n, batch, c0, sums);
        c0 += 8;
    }
    while c0 < n {
        column_sums_panel::<T, 1>(d, n, batch, c0, sums);
        c0 += 1;
    }
}

/// Columns `c0..c0 + N` of [`column_sums`].
#[inline(always)]
fn column_sums_panel<T: Real, const N: usize>(d: &[T], n: usize, batch: usize, c0: usize, sums: &mut [T]) {
    let mut acc = [T::ZERO; N];
    for k in 0..batch {
        for (s, &v) in acc.iter_mut().zip(chunk::<T, N>(d, k * n + c0)) {
            *s += v;
        }
    }
    for (o, s) in chunk_mut::<T, N>(sums, c0).iter_mut().zip(acc) {
        *o += s;
    }
}

/// The `N` values of `v` from `start` as an array reference.
#[inline(always)]
fn chunk<T, const N: usize>(v: &[T], start: usize) -> &[T; N] {
    v[start..].first_chunk::<N>().expect("kernels only ask for blocks inside their operands")
}

/// The `N` values of `v` from `start` as a mutable array reference.
#[inline(always)]
fn chunk_mut<T, const N: usize>(v: &mut [T], start: usize) -> &mut [T; N] {
    v[start..].first_chunk_mut::<N>().expect("kernels only ask for blocks inside their operands")
}
