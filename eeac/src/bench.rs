//! `eeac bench`: throughput of the hot paths, measured in this process.
//!
//! Each figure is the median over `--rounds` timed rounds (with the smallest
//! and largest beside it), so a noisy shared machine shows as a wide range
//! rather than a wrong number. Units are environment steps or samples per
//! second.
//!
//! * `env/vec256/physics` and `env/vec256/full` — one call steps 256
//!   environments without and with actuator noise.
//! * `policy/act256` and `policy/sample256` — batched inference of 256
//!   observations: the mean, and a sampled action with its log-probability.
//! * `cpu/fma-peak` — this core's peak `f32` multiply-add rate on the
//!   network kernel path in use ([`fma_probe`]: 12 independent chains of
//!   full vectors), GFLOP/s.
//! * `learner/mb32` and `learner/mb512` — one PPO epoch over a 5000-sample
//!   rollout (values, GAE, shuffled minibatches of forward + backward + Adam
//!   for both networks), in samples per second per epoch.
//!   `learner/mb32` uses the learner's threads (two on a machine with two
//!   cores or more, unless `EEAC_LEARNER_THREADS` says otherwise),
//!   `learner/mb32/1thread` one and `learner/mb32/2threads` two.
//! * `learner/steady` — what a training run's updates see: a learner that
//!   has done one update does [`STEADY_UPDATES`] more with the paper's
//!   hyperparameters (two 5000-sample chunks, 5 epochs, minibatch 32, the
//!   learner's threads), in samples per second per epoch; its fifth is the
//!   learner's ceiling in environment steps per second. `learner/mb32`
//!   times single updates of fresh learners, and reads lower.
//! * `learner/gflops` — `learner/mb32/1thread` (one core) as dense arithmetic: each
//!   sample-epoch costs the multiply-adds of both networks' forward pass,
//!   weight gradients and back-propagated deltas ([`dense_flops_per_sample`],
//!   15.0 kflop with the paper's networks; Adam, the loss and the rest come
//!   on top uncounted), GFLOP/s; `learner/peak-fraction` is that over the
//!   median `cpu/fma-peak`, in percent.
//! * `grpc/ingest` — what the learner service accepts over loopback gRPC
//!   from 4 synthetic actors streaming pre-built 5000-step chunks, edge
//!   validation included, nothing trained: environment steps per second.
//! * `shm/ingest` — the same over shared memory: 4 synthetic actors, each an
//!   iceoryx2 publisher registered like a real shm actor, lay out and send
//!   the chunk; the learner's shm thread decodes, validates and queues it.
//! * `shm/broadcast8/p50`, `shm/broadcast8/p99` — parameter broadcast
//!   latency to 8 subscriber threads asleep on the event listener, from the
//!   learner's send to a subscriber holding the checked snapshot, over 200
//!   versions per round: microseconds.
//! * `os/wake8/p50`, `os/wake8/p99` — the operating system's floor for the
//!   same: 8 threads asleep on bare Unix datagram sockets (what iceoryx2's
//!   events use underneath), woken one by one, no payload.
//! * `train/inproc` — end-to-end training with the paper's hyperparameters
//!   (default configuration, 2 actor threads): environment steps per second.
//! * `train/shm`, `train/grpc` — the same run as a learner process and 2
//!   actor processes over shared memory and over loopback gRPC (process
//!   start-up included).
//! * `train/actorsA/envsE` — `train/inproc` with `A` actor threads of `E`
//!   environments each (1 and 2 actors, 10, 32 and 128 environments), so
//!   `A·E·num_steps` samples per update: environment steps per second.
//! * `follow/without`, `follow/with` — the learner's own training rate (the
//!   last `charts/SPS` of `progress.csv`: steps since its loop started over
//!   the time since) in a `--train-steps` shm run with a checkpoint every
//!   sixth of it, without and with an `eeac follow` process (20 `ep`
//!   episodes per checkpoint) evaluating beside it; they take turns within
//!   each round.
//! * `status/without`, `status/with` — the same rate in the same run
//!   without and with 64 clients, each on its own connection, polling
//!   `GetStatus` and `ListCheckpoints` every 0.4 s (up to 320 calls a
//!   second) at the lowest CPU priority; in turns within each round.
//!
//! `--figure FILE.png` draws each group measured in turns, one panel per
//! group, every round's figure per benchmark (PNG and SVG).
//!
//! The network kernel path (`EEAC_KERNEL`, by default the best this CPU
//! has) is printed above the table.

use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use eeac_actor::RolloutWorker;
use eeac_actor::remote::Plane;
use eeac_common::Config;
use eeac_common::agent::Agent;
use eeac_common::env::{ACT_DIM, VecEnv};
use eeac_common::nn::{Kernel, Mlp, fma_probe};
use eeac_common::observation::BASE_OBS_DIM as OBS_DIM;
use eeac_common::rollout::TrajectoryChunk;
use eeac_common::seed;
use eeac_learner::Learner;
use serde::Serialize;

use crate::launch::{Evaluation, launch};
use crate::options::{ConfigArgs, RunArgs};

/// What to measure and how to show it: the flags of `eeac bench`.
#[derive(Clone, Debug)]
pub struct Options {
    /// Timed rounds per benchmark (the median is reported).
    pub rounds: u32,
    /// Steps of each end-to-end training round.
    pub train_steps: u64,
    /// Run only the benchmarks whose name contains one of these (all if
    /// empty).
    pub only: Vec<String>,
    /// Print JSON instead of a table.
    pub json: bool,
    /// Draw the benchmarks measured in turns to this PNG (and SVG) file.
    pub figure: Option<std::path::PathBuf>,
}

/// Timed updates of `learner/steady` after its warm-up update.
const STEADY_UPDATES: usize = 3;

/// One benchmark's result.
#[derive(Debug, Serialize)]
struct Measurement {
    /// Benchmark name.
    name: &'static str,
    /// Unit of the figures.
    unit: &'static str,
    /// Median over the rounds.
    median: f64,
    /// Slowest round.
    min: f64,
    /// Fastest round.
    max: f64,
    /// Every round's figure, in order.
    rounds: Vec<f64>,
}

impl Measurement {
    fn of(name: &'static str, unit: &'static str, rounds: Vec<f64>) -> Measurement {
        let mut v = rounds.clone();
        v.sort_by(f64::total_cmp);
        Measurement { name, unit, median: v[v.len() / 2], min: v[0], max: v[v.len() - 1], rounds }
    }
}

/// The selected benchmarks and their results.
struct Bench<'a> {
    args: &'a Options,
    results: Vec<Measurement>,
    /// The names of each group measured in turns, for `--figure`.
    groups: Vec<Vec<&'static str>>,
}

impl Bench<'_> {
    /// Whether `--only` selects `name` (everything without `--only`).
    fn wanted(&self, name: &str) -> bool {
        self.args.only.is_empty() || self.args.only.iter().any(|o| name.contains(o.as_str()))
    }

    /// Times `round` `--rounds` times if `name` is selected.
    fn measure(
        &mut self,
        name: &'static str,
        unit: &'static str,
        mut round: impl FnMut() -> Result<f64>,
    ) -> Result<()> {
        if !self.wanted(name) {
            return Ok(());
        }
        if !self.args.json {
            eprintln!("measuring {name} ...");
        }
        let v = (0..self.args.rounds).map(|_| round()).collect::<Result<Vec<f64>>>()?;
        self.results.push(Measurement::of(name, unit, v));
        Ok(())
    }

    /// Times the selected ones of `names` in turns: each round runs each
    /// once, in order.
    fn measure_together(
        &mut self,
        names: &[&'static str],
        unit: &'static str,
        mut round: impl FnMut(&str) -> Result<f64>,
    ) -> Result<()> {
        let names: Vec<&'static str> = names.iter().copied().filter(|n| self.wanted(n)).collect();
        if !self.args.json && !names.is_empty() {
            eprintln!("measuring {} in turns ...", names.join(", "));
        }
        let mut values = vec![Vec::new(); names.len()];
        for _ in 0..self.args.rounds {
            for (i, name) in names.iter().enumerate() {
                values[i].push(round(name)?);
            }
        }
        if !names.is_empty() {
            self.groups.push(names.clone());
        }
        for (name, v) in names.into_iter().zip(values) {
            self.results.push(Measurement::of(name, unit, v));
        }
        Ok(())
    }

    /// Draws every group measured in turns: a panel each, a line per
    /// benchmark over the rounds.
    fn figure(&self, png: &Path) -> Result<()> {
        let panels: Vec<crate::plot::Panel> = self
            .groups
            .iter()
            .map(|names| {
                let series = names
                    .iter()
                    .enumerate()
                    .filter_map(|(i, name)| {
                        let m = self.results.iter().find(|m| m.name == *name)?;
                        Some(crate::plot::Series {
                            name: format!("{name} (median {})", human(m.median, m.unit)),
                            colour: crate::plot::RUN_COLOURS[i % crate::plot::RUN_COLOURS.len()],
                            points: m.rounds.iter().enumerate().map(|(r, v)| (r as f64 + 1.0, *v)).collect(),
                        })
                    })
                    .collect();
                let unit = self.results.iter().find(|m| m.name == names[0]).map_or("", |m| m.unit);
                crate::plot::Panel { y_label: unit.to_owned(), series }
            })
            .collect();
        if panels.is_empty() {
            anyhow::bail!("--figure: no benchmarks measured in turns were selected (train/, follow/ or status/)");
        }
        crate::plot::figure(png, "eeac bench: benchmarks measured in turns, per round", "round", &panels)
    }
}

/// Runs `eeac bench`.
pub fn run(args: &Options) -> Result<()> {
    let mut bench = Bench { args, results: Vec::new(), groups: Vec::new() };

    for (name, noise) in [("env/vec256/physics", false), ("env/vec256/full", true)] {
        let mut config = Config::default();
        config.actuator_noise.enabled = noise;
        let seeds: Vec<u64> = (0..256).collect();
        let mut env = VecEnv::new(&config, &seeds);
        env.set_record_info(false);
        let actions: Vec<f32> = (0..256 * ACT_DIM).map(|k| 0.3 + 0.1 * (k % 5) as f32).collect();
        bench.measure(name, "env steps/s", || {
            let t = Instant::now();
            for _ in 0..400 {
                env.step(&actions)?;
            }
            Ok(400.0 * 256.0 / t.elapsed().as_secs_f64())
        })?;
    }

    let kernel = Kernel::active();
    bench.measure("cpu/fma-peak", "GFLOP/s", || {
        let iterations = 20_000_000;
        let t = Instant::now();
        let (flops, checksum) = fma_probe(kernel, iterations);
        let seconds = t.elapsed().as_secs_f64();
        std::hint::black_box(checksum);
        Ok(flops as f64 / seconds / 1e9)
    })?;
    let peak = bench.results.iter().find(|m| m.name == "cpu/fma-peak").map(|m| m.median);

    let config = Config::default();
    let mut policy = Agent::new(&config).policy;
    let obs: Vec<f32> = (0..256 * OBS_DIM).map(|k| ((k * 37) % 100) as f32 / 50.0 - 1.0).collect();
    let mut actions = vec![0.0; 256 * ACT_DIM];
    let mut logprobs = vec![0.0; 256];
    let mut rng = seed::rng(0, &[]);
    bench.measure("policy/act256", "samples/s", || {
        let t = Instant::now();
        for _ in 0..400 {
            policy.act_deterministic(&obs, &mut actions);
        }
        Ok(400.0 * 256.0 / t.elapsed().as_secs_f64())
    })?;
    bench.measure("policy/sample256", "samples/s", || {
        let t = Instant::now();
        for _ in 0..400 {
            policy.sample(&obs, &mut rng, &mut actions, &mut logprobs);
        }
        Ok(400.0 * 256.0 / t.elapsed().as_secs_f64())
    })?;

    let mut mb32_rounds = Vec::new();
    let threads = eeac_learner::ppo::default_threads();
    for (name, minibatch, threads) in [
        ("learner/mb32", 32usize, threads),
        ("learner/mb32/1thread", 32, 1),
        ("learner/mb32/2threads", 32, 2),
        ("learner/mb512", 512, threads),
    ] {
        let mut config = Config::default();
        config.ppo.minibatch_size = minibatch;
        config.ppo.update_epochs = 1;
        let agent = Agent::new(&config);
        let mut worker = RolloutWorker::new(&config, 0, 10, 0, &agent.snapshot(0))?;
        let chunk = worker.collect()?;
        let is_mb32 = name == "learner/mb32/1thread";
        bench.measure(name, "samples/s/epoch", || {
            let mut learner = Learner::new(&config);
            learner.set_threads(threads);
            let t = Instant::now();
            learner.update(std::slice::from_ref(&chunk))?;
            let rate = chunk.steps() as f64 / t.elapsed().as_secs_f64();
            if is_mb32 {
                mb32_rounds.push(rate);
            }
            Ok(rate)
        })?;
    }
    {
        // The paper's hyperparameters as a training run has them: updates of
        // 2 x 5000 samples, 5 epochs, on one learner that is already warm.
        let config = Config::default();
        let agent = Agent::new(&config);
        let collect = |id| RolloutWorker::new(&config, id, 10, 0, &agent.snapshot(0))?.collect();
        let chunks = [collect(0)?, collect(1)?];
        let samples: usize = chunks.iter().map(TrajectoryChunk::steps).sum();
        let epochs = config.ppo.update_epochs as f64;
        bench.measure("learner/steady", "samples/s/epoch", || {
            let mut learner = Learner::new(&config);
            learner.update(&chunks)?;
            let t = Instant::now();
            for _ in 0..STEADY_UPDATES {
                learner.update(&chunks)?;
            }
            Ok(STEADY_UPDATES as f64 * samples as f64 * epochs / t.elapsed().as_secs_f64())
        })?;
    }
    if !mb32_rounds.is_empty() && bench.wanted("learner/gflops") {
        let agent = Agent::new(&config);
        let flops = dense_flops_per_sample(agent.policy.mlp()) + dense_flops_per_sample(agent.value.mlp());
        let gflops: Vec<f64> = mb32_rounds.iter().map(|r| r * flops / 1e9).collect();
        if let Some(peak) = peak {
            let fraction = gflops.iter().map(|g| 100.0 * g / peak).collect();
            bench.results.push(Measurement::of("learner/gflops", "GFLOP/s", gflops));
            bench.results.push(Measurement::of("learner/peak-fraction", "% of cpu/fma-peak", fraction));
        } else {
            bench.results.push(Measurement::of("learner/gflops", "GFLOP/s", gflops));
        }
    }

    {
        let config = Config::default();
        let agent = Agent::new(&config);
        let chunk = RolloutWorker::new(&config, 0, 10, 0, &agent.snapshot(0))?.collect()?;
        bench.measure("grpc/ingest", "env steps/s", || {
            Ok(eeac_learner::service::measure_ingest(&config, 4, 20, &chunk)?)
        })?;
    }

    {
        let config = Config::default();
        let agent = Agent::new(&config);
        let chunk = RolloutWorker::new(&config, 0, 10, 0, &agent.snapshot(0))?.collect()?;
        bench.measure("shm/ingest", "env steps/s", || {
            Ok(eeac_learner::service::measure_shm_ingest(&config, 4, 100, &chunk)?)
        })?;
    }
    let micros = |mut v: Vec<std::time::Duration>, q: f64| -> Result<f64> {
        let d = eeac_shm::bench::quantile(&mut v, q).ok_or_else(|| anyhow::anyhow!("no deliveries"))?;
        Ok(d.as_secs_f64() * 1e6)
    };
    for (name, q) in [("shm/broadcast8/p50", 0.5), ("shm/broadcast8/p99", 0.99)] {
        bench.measure(name, "µs", || micros(eeac_shm::bench::broadcast_latency(8, 200)?, q))?;
    }
    for (name, q) in [("os/wake8/p50", 0.5), ("os/wake8/p99", 0.99)] {
        bench.measure(name, "µs", || micros(eeac_shm::bench::os_wake_latency(8, 200)?, q))?;
    }

    let mut config = Config::default();
    config.run.total_steps = args.train_steps;
    // The three transports take turns within each round, so a machine that
    // gets busier or quieter during the run biases none of them.
    let steps = args.train_steps;
    bench.measure_together(&["train/inproc", "train/shm", "train/grpc"], "env steps/s", |name| match name {
        "train/inproc" => {
            let dir = std::env::temp_dir().join(format!("eeac-bench-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir)?;
            let sps = crate::inproc::measure(&config, &dir);
            let _ = std::fs::remove_dir_all(&dir);
            sps
        }
        "train/shm" => launched(steps, Plane::Shm),
        _ => launched(steps, Plane::Grpc),
    })?;
    bench.measure_together(&["follow/without", "follow/with"], "env steps/s", |name| {
        followed(steps, name == "follow/with")
    })?;
    bench.measure_together(&["status/without", "status/with"], "env steps/s", |name| {
        polled(steps, name == "status/with")
    })?;
    if let Some(png) = &args.figure {
        bench.figure(png)?;
    }

    // Actors × environments per actor, in turns as above.
    let grid: [(&'static str, usize, usize); 6] = [
        ("train/actors1/envs10", 1, 10),
        ("train/actors1/envs32", 1, 32),
        ("train/actors1/envs128", 1, 128),
        ("train/actors2/envs10", 2, 10),
        ("train/actors2/envs32", 2, 32),
        ("train/actors2/envs128", 2, 128),
    ];
    let names: Vec<&'static str> = grid.iter().map(|g| g.0).collect();
    bench.measure_together(&names, "env steps/s", |name| {
        let (_, actors, envs) =
            grid.iter().find(|g| g.0 == name).copied().ok_or_else(|| anyhow::anyhow!(name.to_owned()))?;
        let mut config = config.clone();
        config.run.actors = actors;
        config.run.envs_per_actor = envs;
        let dir = std::env::temp_dir().join(format!("eeac-bench-grid-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        let sps = crate::inproc::measure(&config, &dir);
        let _ = std::fs::remove_dir_all(&dir);
        sps
    })?;

    if args.json {
        println!("{}", serde_json::to_string_pretty(&bench.results)?);
    } else {
        println!("network kernel path: {kernel} (EEAC_KERNEL forces one); learner threads: {threads}");
        println!("{:<22} {:>14} {:>26}  unit", "benchmark", "median", "range over rounds");
        for m in &bench.results {
            println!(
                "{:<22} {:>14} {:>26}  {}",
                m.name,
                human(m.median, m.unit),
                format!("{} .. {}", human(m.min, m.unit), human(m.max, m.unit)),
                m.unit
            );
        }
    }
    Ok(())
}

/// One `eeac train` run of `steps` through a learner process and actor
/// processes: environment steps per second, start-up included.
fn launched(steps: u64, plane: Plane) -> Result<f64> {
    let dir = std::env::temp_dir().join(format!("eeac-bench-launch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = RunArgs {
        config: ConfigArgs { config: None },
        preset: "eeac".into(),
        steps: Some(steps),
        seed: None,
        actors: None,
        envs: None,
        out: Some(dir.clone()),
        resume: false,
        resume_if_any: false,
        quiet: true,
    };
    let t = Instant::now();
    launch(run, plane, Evaluation::Off)?;
    let sps = steps as f64 / t.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&dir);
    Ok(sps)
}

/// One shm `eeac train` run of `steps` with a checkpoint every sixth of
/// them, with or without an `eeac follow` process beside it: the
/// learner's own training rate, from the last row of its `progress.csv`.
fn followed(steps: u64, follow: bool) -> Result<f64> {
    let (dir, run) = checkpointed_run("follow", steps)?;
    let evaluation = if follow { Evaluation::Into(dir.join("evals")) } else { Evaluation::Off };
    launch(run, Plane::Shm, evaluation)?;
    if follow && !dir.join("evals/run_end.json").exists() {
        anyhow::bail!("the evaluator did not finish following the benchmark run");
    }
    let sps = last_training_rate(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    sps
}

/// A fresh scratch directory `eeac-bench-NAME-PID` and the arguments of an
/// `eeac` preset run of `steps` in it with a checkpoint every sixth of them.
fn checkpointed_run(name: &str, steps: u64) -> Result<(std::path::PathBuf, RunArgs)> {
    let dir = std::env::temp_dir().join(format!("eeac-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let mut config = Config::preset("eeac")?;
    config.run.checkpoint_every_steps = (steps / 6).max(1);
    let config_path = dir.join("bench.toml");
    std::fs::write(&config_path, config.to_toml_string())?;
    let run = RunArgs {
        config: ConfigArgs { config: Some(config_path) },
        preset: "eeac".into(),
        steps: Some(steps),
        seed: None,
        actors: None,
        envs: None,
        out: Some(dir.join("run")),
        resume: false,
        resume_if_any: false,
        quiet: true,
    };
    Ok((dir, run))
}

/// The learner's own training rate of the run in `dir/run`: the last
/// `charts/SPS` of its `progress.csv`.
fn last_training_rate(dir: &Path) -> Result<f64> {
    let progress = std::fs::read_to_string(dir.join("run/progress.csv"))?;
    progress
        .lines()
        .last()
        .and_then(|row| row.split(',').nth(3))
        .and_then(|v| v.parse::<f64>().ok())
        .ok_or_else(|| anyhow::anyhow!("the benchmark run wrote no progress row"))
}

/// Concurrent clients of `status/with`.
const STATUS_CLIENTS: usize = 64;
/// Each status client's pause between two rounds (a `GetStatus` and a
/// `ListCheckpoints`): up to 320 calls a second from 64 clients.
const STATUS_PAUSE: std::time::Duration = std::time::Duration::from_millis(400);

/// What the status clients of one `status/with` round saw.
#[derive(Default)]
struct StatusLoad {
    calls: std::sync::atomic::AtomicU64,
    failures: std::sync::atomic::AtomicU64,
    /// The smallest `env_steps` of any answer: where the load began.
    first_step: std::sync::atomic::AtomicU64,
}

/// One shm `eeac train` run of `steps` with a checkpoint every sixth of
/// them, with or without [`STATUS_CLIENTS`] clients polling `GetStatus` and
/// `ListCheckpoints` over their own connections: the learner's own
/// training rate, from the last row of its `progress.csv`. The clients run
/// on one thread of this process at the lowest CPU priority, so that on a
/// small machine the figure is the learner's cost of answering rather than
/// the clients' cost of asking (real clients run elsewhere). Each client
/// stops at its first failed call or once the run has made nine tenths of
/// its steps. A round whose calls failed, or whose load began after half
/// the run (a short `--train-steps`), is said on standard error: its
/// figure is then not that of a loaded run. That every call answers is
/// checked by the e2e load test, not here.
fn polled(steps: u64, load: bool) -> Result<f64> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let (dir, run) = checkpointed_run("status", steps)?;
    let done = Arc::new(AtomicBool::new(false));
    let seen = Arc::new(StatusLoad { first_step: u64::MAX.into(), ..StatusLoad::default() });
    let mut generator = None;
    let launched = crate::launch::launch_beside(run, Plane::Shm, Evaluation::Off, |url| {
        if !load {
            return;
        }
        let (url, done, seen) = (url.to_owned(), done.clone(), seen.clone());
        generator = Some(std::thread::spawn(move || -> Result<()> {
            lowest_priority_for_this_thread();
            let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
            rt.block_on(async move {
                let plaintext = eeac_proto::client::ClientTls::default();
                let mut tasks = Vec::new();
                for _ in 0..STATUS_CLIENTS {
                    let Ok(mut c) = crate::client::client(&url, None, &plaintext).await else {
                        seen.failures.fetch_add(1, Ordering::Relaxed);
                        break;
                    };
                    let (done, seen) = (done.clone(), seen.clone());
                    tasks.push(tokio::spawn(async move {
                        while !done.load(Ordering::SeqCst) {
                            let status = c.get_status(eeac_proto::v1::StatusRequest {}).await;
                            let list = c.list_checkpoints(eeac_proto::v1::ListCheckpointsRequest {}).await;
                            seen.calls.fetch_add(2, Ordering::Relaxed);
                            let (Ok(status), Ok(_)) = (status, list) else {
                                seen.failures.fetch_add(1, Ordering::Relaxed);
                                break;
                            };
                            let at = status.into_inner().env_steps;
                            seen.first_step.fetch_min(at, Ordering::Relaxed);
                            if at * 10 >= steps * 9 {
                                break;
                            }
                            tokio::time::sleep(STATUS_PAUSE).await;
                        }
                    }));
                }
                for t in tasks {
                    t.await?;
                }
                Ok(())
            })
        }));
    });
    done.store(true, Ordering::SeqCst);
    let generated = generator.map(|g| g.join().map_err(|_| anyhow::anyhow!("the status clients panicked")));
    launched?;
    if let Some(generated) = generated {
        generated??;
        let (calls, failures, first) = (
            seen.calls.load(Ordering::SeqCst),
            seen.failures.load(Ordering::SeqCst),
            seen.first_step.load(Ordering::SeqCst),
        );
        if failures > 0 || first > steps / 2 {
            let began = if first == u64::MAX { "never".to_owned() } else { format!("at step {first}") };
            eprintln!(
                "status/with: {failures} of {calls} calls failed and the load began {began} of {steps}; \
                 this round's figure is not that of a loaded run"
            );
        }
    }
    let sps = last_training_rate(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    sps
}

/// Lowers the calling thread's CPU priority to the least with `renice`
/// (threads it starts inherit it); where that is not available the thread
/// keeps its priority.
fn lowest_priority_for_this_thread() {
    let tid = std::fs::read_link("/proc/thread-self")
        .ok()
        .and_then(|link| link.file_name().and_then(|t| t.to_str()).map(str::to_owned));
    if let Some(tid) = tid {
        let _ = std::process::Command::new("renice")
            .args(["-n", "19", "-p", &tid])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status();
    }
}

/// Floating-point operations of the dense layers of `mlp` for one sample
/// of a training pass: the forward pass, the weight gradient and the delta
/// passed to every layer but the first, 2 per multiply-add.
fn dense_flops_per_sample(mlp: &Mlp) -> f64 {
    let macs: usize = mlp.sizes().windows(2).enumerate().map(|(l, w)| w[0] * w[1] * if l == 0 { 2 } else { 3 }).sum();
    2.0 * macs as f64
}

/// `12.3 M`, `456.7 k`, `35.2` (for microseconds and small rates).
fn human(v: f64, unit: &str) -> String {
    if unit == "µs" || v < 1e3 {
        format!("{v:.1}")
    } else if v >= 1e6 {
        format!("{:.2} M", v / 1e6)
    } else {
        format!("{:.1} k", v / 1e3)
    }
}
