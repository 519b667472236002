//! Environment throughput: one environment, and vectorised batches.
//!
//! `physics` groups run with actuator noise off (the rig kernel, rewards and
//! observations, no random draws per step); `full` groups use the default
//! configuration (OU noise on). Throughput is reported in env steps.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use eeac_common::Config;
use eeac_common::env::{Env, VecEnv};
use std::hint::black_box;

fn configs() -> [(&'static str, Config); 2] {
    let mut physics = Config::default();
    physics.actuator_noise.enabled = false;
    [("physics", physics), ("full", Config::default())]
}

fn single(c: &mut Criterion) {
    let mut group = c.benchmark_group("env_step_single");
    group.throughput(Throughput::Elements(1));
    for (name, config) in configs() {
        let mut env = Env::new(&config, 1);
        group.bench_function(name, |b| b.iter(|| black_box(env.step(black_box([0.6, 0.4, 0.55, 0.45])))));
    }
    group.finish();
}

fn batched(c: &mut Criterion) {
    let mut group = c.benchmark_group("vec_env_step");
    for n in [256usize] {
        for (name, config) in configs() {
            let seeds: Vec<u64> = (0..n as u64).collect();
            let actions: Vec<f32> = (0..n * 4).map(|k| 0.3 + 0.4 * ((k % 5) as f32 / 4.0)).collect();
            group.throughput(Throughput::Elements(n as u64));
            let mut env = VecEnv::new(&config, &seeds);
            group.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| env.step(black_box(&actions)).expect("finite actions"))
            });
            let mut env = VecEnv::new(&config, &seeds);
            env.set_record_info(false);
            group.bench_with_input(BenchmarkId::new(format!("{name}_no_info"), n), &n, |b, _| {
                b.iter(|| env.step(black_box(&actions)).expect("finite actions"))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, single, batched);
criterion_main!(benches);
