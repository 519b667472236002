//! Benchmarks of the network hot paths.
//!
//! - `nn/ppo_step/PATH/B`: one learner gradient step on a minibatch of `B`
//!   samples on the kernel path `PATH` (each one this CPU has): the PPO loss and its gradient for the policy (sigmoid head)
//!   and the value net, the global gradient-norm clip, and an Adam update of
//!   both networks. The paper's minibatch is 32 (docs/reference/ppo.md §3, Table I).
//! - `nn/ppo_step_gru/PATH/B`: the same step for a recurrent policy (a GRU
//!   of 32 units in place of the first tanh layer, `ppo.recurrent = "gru"`)
//!   on `B / 16` sequences of 16 steps, the GRU's backward pass through
//!   time included; the value net is the same MLP. Side by side with
//!   `nn/ppo_step` at the same `B`, the cost of the recurrent policy.
//! - `nn/act_deterministic/PATH/256`: batched inference of the policy mean, as an
//!   actor runs it for its environments.
//!
//! Throughput is reported in samples per second. The step benchmark updates
//! the networks on the same minibatch again and again, so after a while every
//! ratio is clipped; the cost does not depend on that (the passes are dense).
//! Run: `cargo bench -p eeac-common --bench nn`.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use eeac_common::env::ACT_DIM;
use eeac_common::nn::{
    Adam, Head, Kernel, Minibatch, Policy, PpoCoefs, PpoLoss, Real, Sequences, Value, clip_grad_norm,
};
use eeac_common::observation::BASE_OBS_DIM as OBS_DIM;
use eeac_common::seed::{self, Rng};

/// The spec's coefficients (Table I and CleanRL defaults).
const COEFS: PpoCoefs = PpoCoefs { clip_coef: 0.2, vf_coef: 0.5, ent_coef: 0.0, norm_adv: true, clip_vloss: true };

/// Max global gradient norm (docs/reference/ppo.md §3).
const MAX_GRAD_NORM: f64 = 0.5;

/// Adam step size of Table I before annealing.
const LEARNING_RATE: f64 = 1e-4;

/// `n` draws of N(0, scale²).
fn normal(n: usize, scale: f32, rng: &mut Rng) -> Vec<f32> {
    (0..n).map(|_| scale * f32::sample_standard_normal(rng)).collect()
}

fn ppo_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("nn/ppo_step");
    for kernel in Kernel::available() {
        for batch in [32usize, 64, 512] {
            let mut rng = seed::rng(1, &[batch as u64]);
            let mut policy = Policy::<f32>::new(Head::Sigmoid, OBS_DIM, -1.6, &mut rng);
            let mut value = Value::<f32>::new(OBS_DIM, &mut rng);
            policy.set_kernel(kernel);
            value.set_kernel(kernel);
            // A minibatch as a rollout would produce it.
            let b_obs = normal(batch * OBS_DIM, 0.5, &mut rng);
            let mut b_actions = vec![0.0; batch * ACT_DIM];
            let mut b_logprobs = vec![0.0; batch];
            policy.sample(&b_obs, &mut rng, &mut b_actions, &mut b_logprobs);
            let (b_values, b_advantages, b_returns) = critic_targets(&mut value, &b_obs, &mut rng);
            let mb = Minibatch {
                b_obs: &b_obs,
                b_actions: &b_actions,
                b_logprobs: &b_logprobs,
                b_advantages: &b_advantages,
                b_returns: &b_returns,
                b_values: &b_values,
                seq: None,
            };

            bench_step(&mut group, kernel, batch, &mut policy, &mut value, &mb);
        }
    }
    group.finish();
}

/// The value net's values of a minibatch's observations, advantages drawn
/// from N(0, 1), and the returns they imply (value + advantage), as the
/// learner's assembly would hand them to the loss.
fn critic_targets(value: &mut Value<f32>, b_obs: &[f32], rng: &mut Rng) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut b_values = vec![0.0; b_obs.len() / OBS_DIM];
    value.forward(b_obs, &mut b_values);
    let b_advantages = normal(b_values.len(), 1.0, rng);
    let b_returns = b_values.iter().zip(&b_advantages).map(|(v, a)| v + a).collect();
    (b_values, b_advantages, b_returns)
}

/// Times one learner gradient step on `mb` (the PPO loss and gradient of
/// both networks, the global norm clip, Adam on both) under
/// `kernel/batch`: the one timed body of `nn/ppo_step` and
/// `nn/ppo_step_gru`, so the two differ only in the policy.
fn bench_step(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    kernel: Kernel,
    batch: usize,
    policy: &mut Policy<f32>,
    value: &mut Value<f32>,
    mb: &Minibatch<'_>,
) {
    let mut adam_pi = Adam::new(policy.params().len());
    let mut adam_v = Adam::new(value.params().len());
    let mut grad_pi = vec![0.0; policy.params().len()];
    let mut grad_v = vec![0.0; value.params().len()];
    let mut ppo = PpoLoss::new();
    group.throughput(Throughput::Elements(batch as u64));
    group.bench_function(BenchmarkId::new(kernel.name(), batch), |b| {
        b.iter(|| {
            let stats = ppo.compute(policy, value, black_box(mb), &COEFS, &mut grad_pi, &mut grad_v);
            let norm = clip_grad_norm(&mut [&mut grad_pi[..], &mut grad_v[..]], MAX_GRAD_NORM);
            adam_pi.step_on(kernel, policy.params_mut(), &grad_pi, LEARNING_RATE);
            adam_v.step_on(kernel, value.params_mut(), &grad_v, LEARNING_RATE);
            black_box((stats, norm))
        })
    });
}

/// Units of the benchmarked GRU and steps of its sequences.
const GRU_HIDDEN: usize = 32;
const SEQ_STEPS: usize = 16;

fn ppo_step_gru(c: &mut Criterion) {
    let mut group = c.benchmark_group("nn/ppo_step_gru");
    for kernel in Kernel::available() {
        for batch in [32usize, 64, 512] {
            let seqs = batch / SEQ_STEPS;
            let mut rng = seed::rng(1, &[batch as u64]);
            let mut policy = Policy::<f32>::with_gru(Head::Sigmoid, OBS_DIM, GRU_HIDDEN, -1.6, &mut rng);
            let mut value = Value::<f32>::new(OBS_DIM, &mut rng);
            policy.set_kernel(kernel);
            value.set_kernel(kernel);
            // Sequences as an actor steps them, time-major.
            let b_obs = normal(batch * OBS_DIM, 0.5, &mut rng);
            let h0 = normal(seqs * GRU_HIDDEN, 0.3, &mut rng);
            let resets = vec![false; batch];
            let mut b_actions = vec![0.0; batch * ACT_DIM];
            let mut b_logprobs = vec![0.0; batch];
            let mut state = h0.clone();
            for t in 0..SEQ_STEPS {
                let rows = t * seqs..(t + 1) * seqs;
                policy.sample_step(
                    &b_obs[rows.start * OBS_DIM..rows.end * OBS_DIM],
                    &mut state,
                    &mut rng,
                    &mut b_actions[rows.start * ACT_DIM..rows.end * ACT_DIM],
                    &mut b_logprobs[rows],
                );
            }
            let (b_values, b_advantages, b_returns) = critic_targets(&mut value, &b_obs, &mut rng);
            let mb = Minibatch {
                b_obs: &b_obs,
                b_actions: &b_actions,
                b_logprobs: &b_logprobs,
                b_advantages: &b_advantages,
                b_returns: &b_returns,
                b_values: &b_values,
                seq: Some(Sequences { h0: &h0, resets: &resets }),
            };
            bench_step(&mut group, kernel, batch, &mut policy, &mut value, &mb);
        }
    }
    group.finish();
}

fn act_deterministic(c: &mut Criterion) {
    let batch = 256;
    let mut rng = seed::rng(2, &[]);
    let mut policy = Policy::<f32>::new(Head::Sigmoid, OBS_DIM, -1.6, &mut rng);
    let obs = normal(batch * OBS_DIM, 0.5, &mut rng);
    let mut actions = vec![0.0; batch * ACT_DIM];
    let mut group = c.benchmark_group("nn/act_deterministic");
    group.throughput(Throughput::Elements(batch as u64));
    for kernel in Kernel::available() {
        policy.set_kernel(kernel);
        group.bench_function(BenchmarkId::new(kernel.name(), batch), |b| {
            b.iter(|| {
                policy.act_deterministic(black_box(&obs), &mut actions);
                black_box(&actions);
            })
        });
    }
    group.finish();
}

criterion_group!(benches, ppo_step, ppo_step_gru, act_deterministic);
criterion_main!(benches);
