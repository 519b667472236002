//! The epochs of an update on two threads, the value net on the second.
//!
//! The two networks' losses, gradients and Adam steps are independent; the
//! only thing they share in a minibatch step is the global gradient norm.
//! So each thread owns one network for the whole update (its parameters,
//! gradient, Adam state and activations stay in that core's cache), gathers
//! its own copy of each minibatch, and the two meet once per minibatch to
//! add their sums of squares. A step on the value thread:
//!
//! 1. wait for message `k` from the update thread: the norm of minibatch
//!    `k − 1` and the indices of minibatch `k` (or the end);
//! 2. clip and take the Adam step of `k − 1`;
//! 3. gather `k`, the value loss and gradient, its sum of squares, and
//!    hand them back (`to_main`).
//!
//! The update thread does the same with the policy and, once the value
//! half of `k` is in, takes the norm and sends message `k + 1` before its
//! own Adam step, so both Adam steps run at once. Each network sees
//! exactly the arithmetic of the one-thread path (`finish_step`) in the
//! same order, and the norm is `sqrt(0 + s_pi + s_v)` on both paths: the
//! bits are the same (tested).
//!
//! The threads wait for each other by spinning for [`SPIN`] and then
//! sleeping on a condition variable. A wait that has to sleep means the
//! partner was off its core: the machine has other work (another run, busy
//! actors, a test suite), and every minibatch then costs a wake-up. So
//! after [`MAX_SLEEPS`] of them in one update the value thread is told to
//! finish and hands its network back, and the update goes on on one thread;
//! the learner then stays on one thread for a while before it tries two
//! again (`Learner::split_backoff`). Both paths give the same bits, so the
//! choice, made from timing, never changes a result.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, PoisonError};
use std::time::{Duration, Instant};

use eeac_common::nn::{PpoCoefs, PpoLossStats, grad_sum_of_squares, scale_gradients};

use super::batch::{Batch, MinibatchBuffers};
use super::step::{PolicySide, StepResult, ValueSide, gather_policy, mask_policy_grads, policy_adam_step, policy_loss};

/// How long a waiting thread spins before it sleeps: a few minibatch
/// steps (each takes tens of microseconds).
const SPIN: Duration = Duration::from_micros(200);

/// Waits that outlast the spin in one update before it goes on on one
/// thread.
pub(super) const MAX_SLEEPS: u32 = 8;

/// A sequence number one thread raises and the other waits for.
#[derive(Default)]
struct Handoff {
    seq: AtomicU64,
    /// The waiter is asleep (or about to be) on `wake`.
    asleep: AtomicBool,
    lock: Mutex<()>,
    wake: Condvar,
}

impl Handoff {
    /// Raises the sequence number to `seq` and wakes the waiter if it
    /// sleeps. Everything stored before is visible to the waiter once it
    /// sees `seq`.
    fn publish(&self, seq: u64) {
        self.seq.store(seq, Ordering::SeqCst);
        // Either the waiter's check after it set `asleep` sees `seq`, or
        // this load sees `asleep` (both are SeqCst): no wake-up is lost.
        if self.asleep.load(Ordering::SeqCst) {
            let _guard = self.lock.lock().unwrap_or_else(PoisonError::into_inner);
            self.wake.notify_one();
        }
    }

    /// Waits until the sequence number is at least `seq`; false if `stop`
    /// was set first. Counts in `sleeps` a wait that outlasted the spin.
    fn wait(&self, seq: u64, stop: &AtomicBool, sleeps: &AtomicU32) -> bool {
        let ready = || self.seq.load(Ordering::SeqCst) >= seq;
        let stopped = || stop.load(Ordering::SeqCst);
        let start = Instant::now();
        while start.elapsed() < SPIN {
            for _ in 0..64 {
                if ready() {
                    return true;
                }
                std::hint::spin_loop();
            }
            if stopped() {
                return false;
            }
        }
        sleeps.fetch_add(1, Ordering::Relaxed);
        let mut guard = self.lock.lock().unwrap_or_else(PoisonError::into_inner);
        self.asleep.store(true, Ordering::SeqCst);
        while !ready() && !stopped() {
            // The timeout only bounds how late a `stop` is noticed.
            guard = self.wake.wait_timeout(guard, Duration::from_millis(5)).unwrap_or_else(PoisonError::into_inner).0;
        }
        self.asleep.store(false, Ordering::SeqCst);
        ready()
    }
}

/// What the two threads exchange.
#[derive(Default)]
pub(super) struct Exchange {
    /// Messages to the value thread: `k + 1` once message `k` is written.
    to_value: Handoff,
    /// Answers to the update thread: `k + 1` once minibatch `k`'s value
    /// half is written.
    to_main: Handoff,
    /// Set when the update ends early (a divergence, a panic): the value
    /// thread returns without another Adam step.
    stop: AtomicBool,
    /// Waits, on either thread, that outlasted [`SPIN`]: the partner was
    /// off its core.
    sleeps: AtomicU32,
    /// Message `k`: the indices of minibatch `k` (empty: no more
    /// minibatches) ...
    indices: Mutex<Vec<usize>>,
    /// ... and the global norm of minibatch `k − 1` (`f64` bits).
    norm: AtomicU64,
    /// Answer `k`: the value gradient's sum of squares (`f64` bits) ...
    value_squares: AtomicU64,
    /// ... and the value loss.
    value_loss: AtomicU64,
}

impl Exchange {
    /// Waits so far that outlasted the spin.
    pub(super) fn sleeps(&self) -> u32 {
        self.sleeps.load(Ordering::Relaxed)
    }
}

/// Sets [`Exchange::stop`] when dropped, unless disarmed: a thread that
/// leaves early (an error, a panic) releases the other.
pub(super) struct StopOnDrop<'a> {
    x: &'a Exchange,
    armed: bool,
}

impl<'a> StopOnDrop<'a> {
    /// Armed.
    pub(super) fn new(x: &'a Exchange) -> Self {
        StopOnDrop { x, armed: true }
    }

    /// The thread ends normally: nothing to stop.
    pub(super) fn disarm(mut self) {
        self.armed = false;
    }
}

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        if self.armed {
            self.x.stop.store(true, Ordering::SeqCst);
            self.x.to_value.publish(u64::MAX);
            self.x.to_main.publish(u64::MAX);
        }
    }
}

/// The value thread: follows the update thread's messages until the end of
/// the update (or a stop).
pub(super) fn value_thread(
    x: &Exchange,
    v: &mut ValueSide<'_>,
    batch: &Batch,
    obs_dim: usize,
    coefs: &PpoCoefs,
    max_grad_norm: f64,
    lr: f64,
) {
    // A panic here must not leave the update thread waiting.
    let guard = StopOnDrop::new(x);
    let mut mb = MinibatchBuffers::default();
    let mut k = 0u64;
    loop {
        if !x.to_value.wait(k + 1, &x.stop, &x.sleeps) || x.stop.load(Ordering::SeqCst) {
            return;
        }
        if k > 0 {
            let norm = f64::from_bits(x.norm.load(Ordering::SeqCst));
            scale_gradients(v.grad, norm, max_grad_norm);
            v.adam.step(v.value.params_mut(), v.grad, lr);
        }
        {
            let indices = x.indices.lock().unwrap_or_else(PoisonError::into_inner);
            if indices.is_empty() {
                guard.disarm();
                return;
            }
            mb.gather(batch, obs_dim, &indices);
        }
        let v_loss = v.loss.value_part(v.value, &mb.view(), coefs, v.grad);
        x.value_squares.store(grad_sum_of_squares(v.grad).to_bits(), Ordering::SeqCst);
        x.value_loss.store(v_loss.to_bits(), Ordering::SeqCst);
        k += 1;
        x.to_main.publish(k);
    }
}

/// The update thread's side: one minibatch step per [`MainSide::step`],
/// the policy's Adam step of each deferred to the next call (after the
/// message that lets the value thread take its own) or to
/// [`MainSide::finish`].
pub(super) struct MainSide<'x, 'p> {
    pub(super) x: &'x Exchange,
    pub(super) pi: PolicySide<'p>,
    pub(super) mb: MinibatchBuffers,
    pub(super) batch: &'x Batch,
    pub(super) obs_dim: usize,
    pub(super) max_grad_norm: f64,
    pub(super) log_std_min: Option<f64>,
    pub(super) lr: f64,
    /// Minibatches sent so far.
    pub(super) sent: u64,
    /// The norm of the last minibatch, whose Adam steps are pending.
    pub(super) pending: Option<f64>,
}

impl MainSide<'_, '_> {
    /// Sends message `sent`: the pending norm and the next indices (empty:
    /// the end).
    fn send(&mut self, indices: &[usize]) {
        {
            let mut shared = self.x.indices.lock().unwrap_or_else(PoisonError::into_inner);
            shared.clear();
            shared.extend_from_slice(indices);
        }
        if let Some(norm) = self.pending {
            self.x.norm.store(norm.to_bits(), Ordering::SeqCst);
        }
        self.sent += 1;
        self.x.to_value.publish(self.sent);
    }

    /// The policy's clip and Adam step of the pending minibatch.
    fn apply_pending(&mut self) {
        if let Some(norm) = self.pending.take() {
            scale_gradients(self.pi.grad, norm, self.max_grad_norm);
            policy_adam_step(&mut self.pi, self.log_std_min, self.lr);
        }
    }

    /// One minibatch step: returns its stats and gradient norm, or what
    /// diverged (then neither network takes its Adam step).
    pub(super) fn step(&mut self, indices: &[usize], coefs: &PpoCoefs) -> StepResult {
        self.send(indices);
        self.apply_pending();
        gather_policy(&mut self.mb, self.batch, self.obs_dim, indices, &mut self.pi.caps);
        let pi = &mut self.pi;
        let s: PpoLossStats = policy_loss(pi, &self.mb, coefs);
        mask_policy_grads(pi);
        let policy_squares = grad_sum_of_squares(pi.grad);
        if !self.x.to_main.wait(self.sent, &self.x.stop, &self.x.sleeps) || self.x.stop.load(Ordering::SeqCst) {
            return Err("the value thread");
        }
        let value_squares = f64::from_bits(self.x.value_squares.load(Ordering::SeqCst));
        let v_loss = f64::from_bits(self.x.value_loss.load(Ordering::SeqCst));
        let s = s.with_value_loss(v_loss, coefs);
        if !s.loss.is_finite() {
            return Err("the loss");
        }
        let norm = (0.0 + policy_squares + value_squares).sqrt();
        if !norm.is_finite() {
            return Err("the gradient norm");
        }
        self.pending = Some(norm);
        Ok((s, norm))
    }

    /// After the last minibatch: lets the value thread take its last Adam
    /// step and end, and takes the policy's.
    pub(super) fn finish(&mut self) {
        self.send(&[]);
        self.apply_pending();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wait_longer_than_the_spin_sleeps_and_is_woken_by_the_publish() {
        let (handoff, stop, sleeps) = (Handoff::default(), AtomicBool::new(false), AtomicU32::new(0));
        std::thread::scope(|scope| {
            scope.spawn(|| {
                std::thread::sleep(Duration::from_millis(20));
                handoff.publish(1);
            });
            let start = Instant::now();
            assert!(handoff.wait(1, &stop, &sleeps));
            // Woken by the publish, not by the 5 ms timeouts piling up
            // long after it.
            assert!(start.elapsed() < Duration::from_secs(2), "{:?}", start.elapsed());
        });
        assert_eq!(sleeps.load(Ordering::Relaxed), 1);
        // Already there: no wait, no sleep.
        assert!(handoff.wait(1, &stop, &sleeps));
        assert_eq!(sleeps.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn a_stop_ends_a_wait_that_nothing_would_end() {
        let (handoff, stop, sleeps) = (Handoff::default(), AtomicBool::new(false), AtomicU32::new(0));
        std::thread::scope(|scope| {
            scope.spawn(|| {
                std::thread::sleep(Duration::from_millis(20));
                stop.store(true, Ordering::SeqCst);
            });
            assert!(!handoff.wait(1, &stop, &sleeps));
        });
    }

    #[test]
    fn many_hand_offs_in_both_directions_lose_no_wake_up() {
        // Ping-pong 2000 times; every 100th turn the answer comes late, so
        // the waiter has gone to sleep.
        let (ping, pong, stop, sleeps) =
            (Handoff::default(), Handoff::default(), AtomicBool::new(false), AtomicU32::new(0));
        std::thread::scope(|scope| {
            scope.spawn(|| {
                for k in 1..=2000u64 {
                    assert!(ping.wait(k, &stop, &sleeps));
                    if k % 100 == 0 {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                    pong.publish(k);
                }
            });
            for k in 1..=2000u64 {
                ping.publish(k);
                assert!(pong.wait(k, &stop, &sleeps));
            }
        });
        assert!(sleeps.load(Ordering::Relaxed) >= 10, "the late answers were waited for asleep");
    }
}
