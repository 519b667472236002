//! Adam over a flat parameter slice (Kingma & Ba 2015, algorithm 1), in the
//! form `torch.optim.Adam` computes it.

use super::kernel::{Kernel, KernelOp, Lanes};
use super::real::Real;
use super::{ShapeError, check_len};

/// Decay of the first-moment estimate (Kingma & Ba; torch default).
pub const ADAM_BETA1: f64 = 0.9;
/// Decay of the second-moment estimate (Kingma & Ba; torch default).
pub const ADAM_BETA2: f64 = 0.999;
/// Denominator offset. CleanRL's `ppo_continuous_action.py` passes
/// `eps=1e-5` (torch's default is 1e-8), as do the OpenAI baselines' PPO.
pub const ADAM_EPS: f64 = 1e-5;

/// Adam's state for one flat parameter vector.
///
/// Adam is element-wise, so one `Adam` per network with the same step count
/// and learning rate is exactly one Adam over the concatenation of both
/// networks' parameters, which is what CleanRL's single
/// `optim.Adam(agent.parameters())` does. The fields are public so that a
/// checkpoint can store and restore them; [`Adam::step`] checks the lengths.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam<T: Real = f32> {
    /// First-moment (mean) estimate `m`, one per parameter.
    pub m: Vec<T>,
    /// Second-moment (uncentred variance) estimate `v`, one per parameter.
    pub v: Vec<T>,
    /// Number of steps taken so far; the bias corrections use it.
    pub step: u64,
    /// `β₁`, [`ADAM_BETA1`] unless changed.
    pub beta1: f64,
    /// `β₂`, [`ADAM_BETA2`] unless changed.
    pub beta2: f64,
    /// `ε`, [`ADAM_EPS`] unless changed.
    pub eps: f64,
}

impl<T: Real> Adam<T> {
    /// A fresh optimiser for `len` parameters: zero moments, step 0, and the
    /// constants [`ADAM_BETA1`], [`ADAM_BETA2`], [`ADAM_EPS`].
    pub fn new(len: usize) -> Self {
        Adam {
            m: vec![T::ZERO; len],
            v: vec![T::ZERO; len],
            step: 0,
            beta1: ADAM_BETA1,
            beta2: ADAM_BETA2,
            eps: ADAM_EPS,
        }
    }

    /// An optimiser resumed from a checkpoint's moments and step count, with
    /// the default constants. The moments must have the same length.
    pub fn from_state(m: Vec<T>, v: Vec<T>, step: u64) -> Result<Self, ShapeError> {
        check_len("Adam second moment", m.len(), v.len())?;
        Ok(Adam { m, v, step, ..Adam::new(0) })
    }

    /// One update of `params` with the gradient `grads` and learning rate
    /// `lr` (the learner anneals it):
    ///
    /// ```text
    /// t ← t + 1
    /// m ← β₁ m + (1 − β₁) g
    /// v ← β₂ v + (1 − β₂) g²
    /// p ← p − (lr / (1 − β₁ᵗ)) · m / (√v / √(1 − β₂ᵗ) + ε)
    /// ```
    ///
    /// ε is added after the bias correction of `v`, as in `torch.optim.Adam`
    /// (Kingma & Ba's algorithm 1 writes the same thing with `v̂`).
    ///
    /// One departure: moments that fall below the smallest normal float are
    /// set to zero. A parameter whose gradient stays exactly zero (every
    /// sample of a minibatch clipped, an input feature that is always 0)
    /// otherwise decays its `m` into subnormals within ~800 steps, and x86
    /// handles each subnormal operand in a ~100-cycle microcode assist: in
    /// the benchmark Adam grew to 40 % of a PPO step. Safe Rust cannot set
    /// the CPU's flush-to-zero mode, so it is done here; the values dropped
    /// are below 1.2e-38 and change no update.
    ///
    /// Runs on the process's [`Kernel::active`] path; every path gives the
    /// same bits here (no fused operations).
    ///
    /// # Panics
    /// If `params`, `grads` and the moments differ in length.
    pub fn step(&mut self, params: &mut [T], grads: &[T], lr: f64) {
        self.step_on(Kernel::active(), params, grads, lr);
    }

    /// [`Adam::step`] on the kernel path `kernel`.
    ///
    /// # Panics
    /// As [`Adam::step`].
    pub fn step_on(&mut self, kernel: Kernel, params: &mut [T], grads: &[T], lr: f64) {
        assert_eq!(params.len(), self.m.len(), "Adam was built for {} parameters", self.m.len());
        assert_eq!(grads.len(), self.m.len(), "gradient length");
        assert_eq!(self.v.len(), self.m.len(), "Adam moments differ in length");
        self.step += 1;
        // Bias corrections in f64: β₂ᵗ stays accurate for many steps.
        let t = i32::try_from(self.step).unwrap_or(i32::MAX);
        let bias_correction1 = 1.0 - self.beta1.powi(t);
        let bias_correction2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        let c = Coefficients {
            step_size: T::from_f64(lr / bias_correction1),
            inv_bc2_sqrt: T::from_f64(1.0 / bias_correction2_sqrt),
            beta1: T::from_f64(self.beta1),
            beta2: T::from_f64(self.beta2),
            eps: T::from_f64(self.eps),
            one_minus_beta1: T::from_f64(1.0 - self.beta1),
            one_minus_beta2: T::from_f64(1.0 - self.beta2),
        };
        kernel.run(StepOp { c, params, grads, m: &mut self.m, v: &mut self.v });
    }
}

/// The scalars of one Adam step.
#[derive(Clone, Copy)]
struct Coefficients<T> {
    step_size: T,
    inv_bc2_sqrt: T,
    beta1: T,
    beta2: T,
    eps: T,
    one_minus_beta1: T,
    one_minus_beta2: T,
}

/// The element-wise update of [`Adam::step_on`] as a kernel operation.
struct StepOp<'a, T> {
    c: Coefficients<T>,
    params: &'a mut [T],
    grads: &'a [T],
    m: &'a mut [T],
    v: &'a mut [T],
}

impl<T: Real> KernelOp for StepOp<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<S: pulp::Simd>(self, _lanes: Lanes<S>) {
        let StepOp { c, params, grads, m, v } = self;
        for (((p, &g), m), v) in params.iter_mut().zip(grads).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = flush_subnormal(c.beta1 * *m + c.one_minus_beta1 * g);
            *v = flush_subnormal(c.beta2 * *v + c.one_minus_beta2 * g * g);
            *p -= c.step_size * *m / (v.sqrt() * c.inv_bc2_sqrt + c.eps);
        }
    }
}

/// `x`, or zero if `x` is subnormal (branch-free after vectorisation).
#[inline(always)]
fn flush_subnormal<T: Real>(x: T) -> T {
    if x.abs() < T::MIN_POSITIVE { T::ZERO } else { x }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Real;

    #[test]
    fn two_steps_match_a_hand_computation() {
        let mut adam = Adam::<f64>::new(3);
        let mut p = vec![1.0, -2.0, 0.5];
        let g1 = [0.5, -1.0, 0.0];
        let lr = 0.1;
        adam.step(&mut p, &g1, lr);
        // After one step m̂ = g and v̂ = g², so each parameter moves by
        // lr · g / (|g| + ε): almost exactly lr against the gradient's sign.
        let want1 = [1.0 - lr * 0.5 / (0.5 + 1e-5), -2.0 + lr * 1.0 / (1.0 + 1e-5), 0.5];
        for (a, b) in p.iter().zip(&want1) {
            assert!((a - b).abs() < 1e-15, "{a} vs {b}");
        }
        assert_eq!(adam.step, 1);
        assert!((adam.m[0] - 0.05).abs() < 1e-15 && (adam.v[1] - 0.001).abs() < 1e-15);
        // Second step with g = 0.25 on the first parameter, by hand.
        adam.step(&mut p, &[0.25, 0.0, 0.0], lr);
        let m = 0.9 * 0.05 + 0.1 * 0.25;
        let v = 0.999 * 0.001 * 0.25 + 0.001 * 0.0625;
        let (m_hat, v_hat) = (m / (1.0 - 0.81), v / (1.0 - 0.998_001));
        let want = want1[0] - lr * m_hat / (v_hat.sqrt() + 1e-5);
        assert!((p[0] - want).abs() < 1e-14, "{} vs {want}", p[0]);
        // The second parameter had zero gradient now but momentum moves it on.
        assert!(p[1] > want1[1]);
    }

    #[test]
    fn converges_on_an_ill_conditioned_quadratic() {
        // f(p) = ½ Σ c_i (p_i − t_i)², curvatures spanning four decades.
        let c = [1e-2f32, 1.0, 10.0, 100.0];
        let target = [3.0f32, -1.0, 0.5, 2.0];
        let mut p = vec![0.0f32; 4];
        let mut adam = Adam::new(4);
        for t in 0..3000 {
            let g: Vec<f32> = (0..4).map(|i| c[i] * (p[i] - target[i])).collect();
            let lr = if t < 2000 { 0.05 } else { 0.005 };
            adam.step(&mut p, &g, lr);
        }
        for i in 0..4 {
            assert!((p[i] - target[i]).abs() < 1e-2, "p[{i}] = {} vs {}", p[i], target[i]);
        }
    }

    #[test]
    fn moments_of_a_parameter_without_gradient_never_go_subnormal() {
        let mut adam = Adam::<f32>::new(1);
        let mut p = [1.0f32];
        adam.step(&mut p, &[1.0], 1e-3);
        for _ in 0..2000 {
            adam.step(&mut p, &[0.0], 1e-3);
            assert!(adam.m[0] == 0.0 || adam.m[0].is_normal(), "m = {:e}", adam.m[0]);
        }
        assert_eq!(adam.m[0], 0.0);
        assert!(adam.v[0].is_normal());
    }

    #[test]
    fn every_kernel_path_gives_the_same_bits() {
        let mut rng = crate::seed::rng(3, &[]);
        let n = 1448 + 1345;
        let p0: Vec<f32> = (0..n).map(|_| f32::sample_standard_normal(&mut rng)).collect();
        let grads: Vec<Vec<f32>> =
            (0..5).map(|_| (0..n).map(|_| 1e-3 * f32::sample_standard_normal(&mut rng)).collect()).collect();
        let run = |kernel: Kernel| {
            let (mut p, mut adam) = (p0.clone(), Adam::new(n));
            for g in &grads {
                adam.step_on(kernel, &mut p, g, 3e-4);
            }
            (p, adam)
        };
        let portable = run(Kernel::PORTABLE);
        for kernel in Kernel::available() {
            assert!(run(kernel) == portable, "{kernel}");
        }
    }

    #[test]
    fn state_round_trips_and_lengths_are_checked() {
        let mut a = Adam::<f32>::new(2);
        let mut p = vec![1.0, 2.0];
        a.step(&mut p, &[0.1, -0.3], 0.01);
        let b = Adam::from_state(a.m.clone(), a.v.clone(), a.step).expect("same lengths");
        assert_eq!(a, b);
        assert!(Adam::<f32>::from_state(vec![0.0; 2], vec![0.0; 3], 0).is_err());
    }
}
