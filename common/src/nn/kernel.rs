//! Kernel paths: which instruction set the network maths is compiled for,
//! chosen at run time so that one binary runs on any x86-64 or aarch64 CPU.
//!
//! The kernels themselves are ordinary generic Rust (`dense` and `adam`),
//! written as fixed-size register blocks that the compiler vectorises. A
//! [`Kernel`] decides under which target features that code is compiled and
//! whether products and sums are fused:
//!
//! | name | instruction set | fused multiply-add |
//! |---|---|---|
//! | `portable` | the target's baseline (SSE2 on x86-64) | no |
//! | `avx2` | x86-64-v3: AVX2 + FMA | yes |
//! | `avx512` | x86-64-v4: AVX-512 F/BW/CD/DQ/VL + FMA | yes |
//! | `neon` | aarch64's baseline NEON | yes |
//!
//! The x86 paths are compiled through [`pulp`]'s feature tokens, whose
//! `vectorize` runs a closure inside a function compiled with the token's
//! target features. A token exists only after the CPU was checked for them,
//! so the dispatch needs no `unsafe` here.
//!
//! # What differs between paths
//!
//! Every reduction runs in the same fixed order on every path (the block
//! sizes change, never the order of the additions into one output), so the
//! only arithmetic difference is fusion: a fused path rounds `a·b + c` once
//! instead of twice. Hence
//!
//! - `portable` gives the same bits on every machine;
//! - `avx2`, `avx512` and `neon` give the same bits as each other, and
//!   differ from `portable` in the last bits of a forward or backward pass
//!   (the tests bound it, see `mlp`), which a training run then amplifies
//!   like any rounding difference into a different, equally good run;
//! - Adam uses no fusion, so it gives the same bits on every path.
//!
//! The same binary on the same kind of CPU with the same configuration thus
//! gives bit-identical checkpoints; to reproduce a run on another machine,
//! force the path both have (`EEAC_KERNEL=portable` in the binary).

use std::fmt;
use std::sync::OnceLock;

/// Names of every kernel path, in order of preference (best last).
pub const KERNEL_NAMES: [&str; 4] = ["portable", "avx2", "avx512", "neon"];

/// A kernel path that this CPU can run, ready to dispatch to.
#[derive(Clone, Copy)]
pub struct Kernel(Path);

/// The paths, each holding the proof that the CPU has its features.
#[derive(Clone, Copy)]
enum Path {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2(pulp::x86::V3),
    #[cfg(target_arch = "x86_64")]
    Avx512(pulp::x86::V4),
    #[cfg(target_arch = "aarch64")]
    Neon,
}

/// Why a kernel path cannot be used.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KernelError {
    /// The name is not one of [`KERNEL_NAMES`].
    #[error("unknown kernel path {0:?}: expected one of portable, avx2, avx512, neon")]
    Unknown(String),
    /// This CPU (or architecture) lacks the path's instructions.
    #[error("kernel path {name} is not supported by this CPU (available: {available})")]
    Unsupported {
        /// The path asked for.
        name: String,
        /// The paths this CPU has, comma-separated.
        available: String,
    },
    /// The process already runs on another path.
    #[error("kernel path already set to {current}, cannot switch to {wanted}")]
    AlreadySet {
        /// The path in use.
        current: &'static str,
        /// The path asked for.
        wanted: &'static str,
    },
}

/// The process-wide path, fixed on first use.
static ACTIVE: OnceLock<Kernel> = OnceLock::new();

impl Kernel {
    /// The baseline path, available everywhere: no fusion, the target's
    /// baseline instructions.
    pub const PORTABLE: Kernel = Kernel(Path::Portable);

    /// The best path this CPU supports.
    pub fn detect() -> Kernel {
        Kernel::available().pop().unwrap_or(Kernel::PORTABLE)
    }

    /// Every path this CPU supports, `portable` first and the best last.
    pub fn available() -> Vec<Kernel> {
        #[allow(unused_mut)] // Only the portable path on other architectures.
        let mut paths = vec![Kernel::PORTABLE];
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(v3) = pulp::x86::V3::try_new() {
                paths.push(Kernel(Path::Avx2(v3)));
            }
            if let Some(v4) = pulp::x86::V4::try_new() {
                paths.push(Kernel(Path::Avx512(v4)));
            }
        }
        #[cfg(target_arch = "aarch64")]
        paths.push(Kernel(Path::Neon));
        paths
    }

    /// The path named `name` (one of [`KERNEL_NAMES`]), if this CPU has it.
    pub fn by_name(name: &str) -> Result<Kernel, KernelError> {
        if !KERNEL_NAMES.contains(&name) {
            return Err(KernelError::Unknown(name.to_owned()));
        }
        let available = Kernel::available();
        available.iter().copied().find(|k| k.name() == name).ok_or_else(|| KernelError::Unsupported {
            name: name.to_owned(),
            available: available.iter().map(|k| k.name()).collect::<Vec<_>>().join(", "),
        })
    }

    /// The path's name, as [`Kernel::by_name`] takes it.
    pub fn name(self) -> &'static str {
        match self.0 {
            Path::Portable => "portable",
            #[cfg(target_arch = "x86_64")]
            Path::Avx2(_) => "avx2",
            #[cfg(target_arch = "x86_64")]
            Path::Avx512(_) => "avx512",
            #[cfg(target_arch = "aarch64")]
            Path::Neon => "neon",
        }
    }

    /// Whether the path fuses `a·b + c` into one rounding.
    pub fn fused(self) -> bool {
        !matches!(self.0, Path::Portable)
    }

    /// The process-wide path that new networks use: the one passed to
    /// [`Kernel::set_active`] if it was called first, otherwise
    /// [`Kernel::detect`]'s.
    pub fn active() -> Kernel {
        *ACTIVE.get_or_init(Kernel::detect)
    }

    /// Fixes the process-wide path. It can be set once, before any network
    /// is built; setting the same path again is fine.
    pub fn set_active(kernel: Kernel) -> Result<(), KernelError> {
        let current = *ACTIVE.get_or_init(|| kernel);
        if current == kernel {
            Ok(())
        } else {
            Err(KernelError::AlreadySet { current: current.name(), wanted: kernel.name() })
        }
    }

    /// Runs `op` on this path.
    #[inline]
    pub(crate) fn run<O: KernelOp>(self, op: O) -> O::Output {
        match self.0 {
            Path::Portable => op.run::<pulp::Scalar>(Lanes::Plain),
            #[cfg(target_arch = "x86_64")]
            Path::Avx2(v3) => v3.vectorize(Vectorized(op, v3)),
            #[cfg(target_arch = "x86_64")]
            Path::Avx512(v4) => v4.vectorize(Vectorized(op, v4)),
            #[cfg(target_arch = "aarch64")]
            Path::Neon => op.run::<pulp::Scalar>(Lanes::Fused),
        }
    }
}

impl PartialEq for Kernel {
    fn eq(&self, other: &Self) -> bool {
        self.name() == other.name()
    }
}

impl Eq for Kernel {}

impl fmt::Debug for Kernel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Kernel({})", self.name())
    }
}

impl fmt::Display for Kernel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl Default for Kernel {
    fn default() -> Self {
        Kernel::active()
    }
}

/// Independent accumulator chains of [`fma_probe`]: enough to cover the
/// latency of two FMA pipes (4 cycles × 2) with room to spare, few enough
/// for x86's 16 vector registers.
const PROBE_CHAINS: usize = 12;

/// A microbenchmark body for the peak floating-point rate of `kernel`: runs
/// `iterations` rounds of 12 independent `x ← x·a + b` chains
/// on full `f32` vectors (fused on fused paths) and returns the number of
/// floating-point operations done (2 per lane per multiply-add) and a
/// checksum that keeps the work from being optimised away. The caller
/// times it.
pub fn fma_probe(kernel: Kernel, iterations: u64) -> (u64, f32) {
    kernel.run(ProbeOp { iterations })
}

/// [`fma_probe`] as a kernel operation.
struct ProbeOp {
    iterations: u64,
}

impl KernelOp for ProbeOp {
    type Output = (u64, f32);

    #[inline(always)]
    fn run<S: pulp::Simd>(self, lanes: Lanes<S>) -> (u64, f32) {
        // a·x + b with a just below 1 and b tiny: the chains stay finite
        // and normal for any number of rounds. The operands are opaque to
        // the optimiser, which would otherwise fold the constant chains.
        let (a, b) = (std::hint::black_box(0.999_999_9f32), std::hint::black_box(1e-7f32));
        let iterations = std::hint::black_box(self.iterations);
        match lanes {
            Lanes::Simd(simd) => {
                let (va, vb) = (simd.splat_f32s(a), simd.splat_f32s(b));
                let mut acc: [S::f32s; PROBE_CHAINS] =
                    std::array::from_fn(|i| simd.splat_f32s(std::hint::black_box(1.0 + i as f32)));
                for _ in 0..iterations {
                    for x in &mut acc {
                        *x = simd.mul_add_f32s(*x, va, vb);
                    }
                }
                let lanes = S::F32_LANES;
                let sum = acc.iter().map(first_lane::<S>).sum();
                (2 * (lanes * PROBE_CHAINS) as u64 * iterations, sum)
            }
            _ => {
                // Eight lanes per chain, which the compiler may or may not
                // vectorise: what generic code gets.
                let fused = lanes.fused();
                let mut acc: [[f32; 8]; PROBE_CHAINS] =
                    std::array::from_fn(|i| [std::hint::black_box(1.0 + i as f32); 8]);
                for _ in 0..iterations {
                    for x in acc.iter_mut().flatten() {
                        *x = if fused { x.mul_add(a, b) } else { *x * a + b };
                    }
                }
                let sum = acc.iter().flatten().sum();
                (2 * (8 * PROBE_CHAINS) as u64 * iterations, sum)
            }
        }
    }
}

/// The first lane of an `f32` vector of `S`.
#[inline(always)]
fn first_lane<S: pulp::Simd>(v: &S::f32s) -> f32 {
    let lanes: &[f32] = pulp::bytemuck::cast_slice(std::slice::from_ref(v));
    lanes[0]
}

/// How a kernel computes: the portable path's plain arithmetic, fused
/// multiply-adds in generic code, or explicit `f32` vectors of the pulp
/// instruction set `S` (generic fused code for everything else, such as
/// `f64`, which gives the same bits).
#[derive(Clone, Copy, Debug)]
pub(crate) enum Lanes<S> {
    /// Generic code, `a·b + c` rounded twice.
    Plain,
    /// Generic code, `a·b + c` fused.
    #[cfg_attr(not(target_arch = "aarch64"), allow(dead_code))] // Only NEON runs fused generic code.
    Fused,
    /// `f32` vectors of `S`, fused.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Simd(S),
}

impl<S> Lanes<S> {
    /// Whether `a·b + c` is fused.
    #[inline(always)]
    pub(crate) fn fused(&self) -> bool {
        !matches!(self, Lanes::Plain)
    }
}

/// A computation compiled once per path. Implementations mark `run`
/// `#[inline(always)]` and only call `#[inline(always)]` code in their hot
/// loops, so that all of it is compiled with the path's target features.
pub(crate) trait KernelOp {
    /// What the computation returns.
    type Output;
    /// Runs it the way `lanes` says.
    fn run<S: pulp::Simd>(self, lanes: Lanes<S>) -> Self::Output;
}

/// `op` on the vectors of `S`, as a closure for `pulp`'s `vectorize`.
#[cfg(target_arch = "x86_64")]
struct Vectorized<O, S>(O, S);

#[cfg(target_arch = "x86_64")]
impl<O: KernelOp, S: pulp::Simd> pulp::NullaryFnOnce for Vectorized<O, S> {
    type Output = O::Output;
    #[inline(always)]
    fn call(self) -> O::Output {
        self.0.run(Lanes::Simd(self.1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fma_probe_counts_its_operations() {
        for k in Kernel::available() {
            let (flops, sum) = fma_probe(k, 1000);
            // 12 chains of whole vectors (at least 8 lanes), 2 flops each.
            assert!(flops >= 2 * 12 * 8 * 1000 && flops % (2 * 12 * 1000) == 0, "{k}: {flops}");
            // Each chain moves from 1 towards b / (1 − a) = 1 but stays finite.
            assert!(sum.is_finite() && sum > 0.0, "{k}: {sum}");
        }
    }

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for k in Kernel::available() {
            assert_eq!(Kernel::by_name(k.name()), Ok(k));
        }
        assert_eq!(Kernel::available()[0], Kernel::PORTABLE);
        assert!(!Kernel::PORTABLE.fused());
        assert!(matches!(Kernel::by_name("sse9"), Err(KernelError::Unknown(_))));
        #[cfg(target_arch = "x86_64")]
        assert!(matches!(Kernel::by_name("neon"), Err(KernelError::Unsupported { .. })));
        assert_eq!(Kernel::detect(), *Kernel::available().last().expect("portable is always there"));
    }
}
