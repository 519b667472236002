//! Tests of the update: bit-identical parameters from the same chunks (on
//! one thread and on two), the refusal of bad chunks, annealing, the
//! advantage normalisation, the bootstrap of the rollout values, and an
//! exact resume from a checkpoint.

use super::batch::MinibatchBuffers;
use super::*;

use eeac_common::obs_norm::ObsStats;

/// The paper's observation width.
const OBS_DIM: usize = eeac_common::observation::BASE_OBS_DIM;

#[test]
fn a_chunk_of_another_observation_width_is_refused() {
    let learner = Learner::new(&config());
    let good = chunk(&learner, 0, 0);
    learner.check_chunk(&good).expect("the run's width");
    let mut wide = config();
    wide.obs.error_integral = true;
    let err = learner.check_chunk(&chunk(&Learner::new(&wide), 0, 0)).expect_err("10 values, the run uses 7");
    assert!(err.to_string().contains("observations of 10 values, the run's have 7"), "{err}");
}

fn config() -> Config {
    let mut c = Config::default();
    c.ppo.num_steps = 64;
    c.run.total_steps = 10_000;
    c.ppo.minibatch_size = 32;
    c
}

/// A synthetic chunk: observations and actions from a fixed pattern, the
/// log-probabilities the current policy gives them, and rewards that
/// prefer small first action components.
fn chunk(learner: &Learner, actor: u32, version: u64) -> TrajectoryChunk {
    let obs_dim = learner.config().obs.dim();
    let (n, t) = (4, learner.config().ppo.num_steps);
    let obs: Vec<f32> = (0..n * t * obs_dim).map(|k| ((k * 37 + actor as usize) % 101) as f32 / 50.0 - 1.0).collect();
    let actions: Vec<f32> = (0..n * t * ACT_DIM).map(|k| ((k * 13) % 17) as f32 / 16.0).collect();
    let mut policy = learner.agent().policy.clone();
    let mut logprobs = vec![0.0; n * t];
    let truncated: Vec<bool> = (0..n * t).map(|i| i == n * (t - 1) || (policy.gru().is_some() && i == 21)).collect();
    let mut initial_states = Vec::new();
    if policy.gru().is_some() {
        // Step every environment as an actor does, from a state that an
        // earlier chunk left, zeroing it after an episode end, and keep
        // the state at the start of every segment.
        let (h, len) = (policy.state_dim(), learner.config().ppo.bptt_steps);
        let mut state: Vec<f32> = (0..n * h).map(|k| ((k * 7 + actor as usize) % 11) as f32 / 11.0 - 0.5).collect();
        let log_std = policy.log_std().to_vec();
        let mut mean = vec![0.0; n * ACT_DIM];
        for step in 0..t {
            if step % len == 0 {
                initial_states.extend_from_slice(&state);
            }
            policy.act_deterministic_step(&obs[step * n * obs_dim..(step + 1) * n * obs_dim], &mut state, &mut mean);
            for e in 0..n {
                let i = step * n + e;
                let m = &mean[e * ACT_DIM..(e + 1) * ACT_DIM];
                logprobs[i] = eeac_common::nn::gaussian_log_prob(&actions[i * ACT_DIM..(i + 1) * ACT_DIM], m, &log_std);
                if truncated[i] {
                    state[e * h..(e + 1) * h].fill(0.0);
                }
            }
        }
    } else {
        policy.log_prob(&obs, &actions, &mut logprobs);
    }
    let rewards = (0..n * t).map(|i| -actions[i * ACT_DIM]).collect();
    let finals: Vec<(u32, Vec<f32>)> =
        truncated.iter().enumerate().filter(|(_, t)| **t).map(|(i, _)| (i as u32, vec![0.2; obs_dim])).collect();
    let mut obs_stats = ObsStats::new(obs_dim);
    obs.chunks_exact(obs_dim).for_each(|o| obs_stats.push(o));
    TrajectoryChunk {
        actor_id: actor,
        policy_version: version,
        num_envs: n,
        num_steps: t,
        obs_dim,
        obs,
        actions,
        logprobs,
        rewards,
        terminated: vec![false; n * t],
        truncated,
        next_obs: vec![0.1; n * obs_dim],
        final_obs: finals,
        obs_stats,
        episodes: Vec::new(),
        state_dim: policy.state_dim(),
        initial_states,
    }
}

/// [`config`] with a recurrent policy of 8 units trained on segments of 16
/// steps, two per minibatch.
fn recurrent_config() -> Config {
    let mut c = config();
    c.ppo.recurrent = Recurrent::Gru;
    c.ppo.gru_hidden = 8;
    c.ppo.bptt_steps = 16;
    c
}

#[test]
fn recurrent_updates_are_bit_identical_on_one_thread_and_two() {
    let config = recurrent_config();
    let mut two = Learner::new(&config);
    two.set_split_fallback(false, None);
    let two = same_bits(Learner::new(&config), two);
    assert_eq!(two.split_updates(), 3, "every update ran on two threads");
    // And they learn: the GRU's weights moved.
    let fresh = Learner::new(&config);
    let range = fresh.agent().policy.gru_range();
    assert_ne!(fresh.agent().policy.params()[range.clone()], two.agent().policy.params()[range]);
}

#[test]
fn a_recurrent_minibatch_is_whole_segments_time_major() {
    let learner = Learner::new(&recurrent_config());
    let c = chunk(&learner, 0, 0);
    let mut l = learner;
    l.assemble(std::slice::from_ref(&c), 0.99, 0.95, 0.1);
    let seg = l.batch.segments.as_ref().expect("recurrent");
    // 4 envs x 64 steps in segments of 16: 16 segments, segment-major then env.
    assert_eq!((seg.first.len(), seg.steps, seg.state_dim), (16, 16, 8));
    assert_eq!((seg.first[0], seg.first[1], seg.first[4]), (0, 1, 64));
    let mut samples = Vec::new();
    seg.samples(&[5, 2], &mut samples);
    // Segment 5 is env 1 from step 16, segment 2 env 2 from step 0.
    assert_eq!(&samples[..4], &[16 * 4 + 1, 2, 17 * 4 + 1, 4 + 2]);
    assert_eq!(samples.len(), 32);
    // The episode end at sample 21 (step 5, env 1) resets step 6 of env 1
    // only; a segment's first step never resets (its stored state is
    // already the one after any reset).
    let resets: Vec<usize> = (0..seg.resets.len()).filter(|&i| seg.resets[i]).collect();
    assert_eq!(resets, vec![6 * 4 + 1]);
    let mut mb = MinibatchBuffers::default();
    mb.gather(&l.batch, OBS_DIM, &samples);
    let seq = mb.view().seq.expect("sequences");
    assert_eq!(&seq.h0[..8], &c.initial_states[5 * 8..6 * 8]);
    assert_eq!(&seq.h0[8..], &c.initial_states[2 * 8..3 * 8]);
}

#[test]
fn a_chunk_with_the_wrong_state_width_is_refused_and_changes_nothing() {
    let mut learner = Learner::new(&recurrent_config());
    let good = chunk(&learner, 0, 0);
    learner.check_chunk(&good).expect("the run's state");
    let before = learner.agent().policy.params().to_vec();
    // A state of 7 values per environment: the run's policy keeps 8.
    let mut narrow = good.clone();
    narrow.state_dim = 7;
    narrow.initial_states.truncate(4 * 4 * 7);
    let err = learner.update(&[narrow]).expect_err("7 state values");
    assert!(err.to_string().contains("a policy state of 7 values per environment, the run's policy keeps 8"), "{err}");
    // A feed-forward policy's chunk, and segments of another length.
    let mlp = chunk(&Learner::new(&config()), 0, 0);
    let err = learner.check_chunk(&mlp).expect_err("no state");
    assert!(err.to_string().contains("a policy state of 0 values"), "{err}");
    let mut halves = good.clone();
    halves.initial_states.truncate(2 * 4 * 8);
    let err = learner.check_chunk(&halves).expect_err("2 segments, not 4");
    assert!(err.to_string().contains("initial states of 2 segments per environment"), "{err}");
    // And the other way round: a feed-forward run refuses a state.
    let err = Learner::new(&config()).check_chunk(&good).expect_err("a state for an MLP");
    assert!(err.to_string().contains("the run's policy keeps 0"), "{err}");
    assert_eq!(learner.agent().policy.params(), &before[..]);
    assert_eq!(learner.version(), 0);
}

#[test]
fn a_recurrent_run_resumes_from_a_checkpoint_exactly() {
    let config = recurrent_config();
    let mut a = Learner::new(&config);
    a.update(&[chunk(&a, 0, 0)]).expect("update");
    let checkpoint = a.checkpoint("t");
    assert_eq!(checkpoint.tensors["policy.gru.weight_hh"].shape, vec![24, 8]);
    let bytes = checkpoint.to_bytes().expect("serialises");
    let mut b = Learner::from_checkpoint(&Checkpoint::from_bytes(&bytes).expect("verifies")).expect("loads");
    let c1 = chunk(&a, 0, 1);
    let sa = a.update(std::slice::from_ref(&c1)).expect("update");
    let sb = b.update(&[c1]).expect("update");
    assert_eq!(sa, sb);
    assert_eq!(a.agent().policy.params(), b.agent().policy.params());
    assert_eq!(a.agent().adam_policy, b.agent().adam_policy);
}

#[test]
fn same_chunks_give_bit_identical_parameters() {
    let config = config();
    let mut a = Learner::new(&config);
    let mut b = Learner::new(&config);
    for _ in 0..3 {
        let chunks = [chunk(&a, 0, a.version()), chunk(&a, 1, a.version())];
        let sa = a.update(&chunks).expect("update");
        let sb = b.update(&chunks).expect("update");
        assert_eq!(sa, sb);
    }
    assert_eq!(a.agent().policy.params(), b.agent().policy.params());
    assert_eq!(a.agent().value.params(), b.agent().value.params());
    assert_eq!(a.version(), 3);
    assert_eq!(a.global_step(), 3 * 2 * 4 * 64);
}

#[test]
fn the_log_std_floor_holds_through_updates() {
    let log_std = |l: &Learner| l.agent().policy.log_std().to_vec();
    let run = |floor: Option<f64>| {
        let mut config = config();
        config.ppo.learning_rate = 3e-3;
        config.ppo.log_std_min = floor;
        let mut learner = Learner::new(&config);
        for _ in 0..5 {
            let chunks = [chunk(&learner, 0, learner.version()), chunk(&learner, 1, learner.version())];
            learner.update(&chunks).expect("update");
        }
        log_std(&learner)
    };
    let init = config().ppo.log_std_init as f32;
    let free = run(None);
    // The synthetic rewards pull some log_std down: the floor is not vacuous.
    assert!(free.iter().any(|s| *s < init), "{free:?}");
    let floored = run(Some(f64::from(init)));
    assert!(floored.iter().all(|s| *s >= init), "{floored:?}");
    assert!(floored.contains(&init), "a clamped log_std sits on the floor: {floored:?}");
}

/// `ppo.log_std_final`: after every update `log_std` sits exactly on the
/// closed-form schedule, on one thread and on two, for the MLP and the
/// GRU, while the rest of the policy learns and a learned `log_std` (the
/// control) moves away from it.
#[test]
fn a_scheduled_log_std_follows_its_closed_form_through_updates() {
    let run = |mut config: Config, last: Option<f64>, threads: usize| {
        config.ppo.learning_rate = 3e-3;
        config.ppo.log_std_final = last;
        // 4 updates of 2 chunks x 4 envs x 64 steps over 4 096 steps:
        // fractions 1/8, 2/8, 3/8, 4/8 after them.
        config.run.total_steps = 4_096;
        let mut learner = Learner::new(&config);
        learner.set_threads(threads);
        learner.set_split_fallback(false, None);
        let before = learner.agent().policy.params().to_vec();
        let mut seen = Vec::new();
        for _ in 0..4 {
            let chunks = [chunk(&learner, 0, learner.version()), chunk(&learner, 1, learner.version())];
            let stats = learner.update(&chunks).expect("update");
            seen.push((learner.agent().policy.log_std().to_vec(), stats.mean_std));
        }
        if threads == 2 {
            assert_eq!(learner.split_updates(), 4, "every update ran on two threads");
        }
        let range = learner.agent().policy.log_std_range();
        let after = learner.agent().policy.params();
        assert!(after[..range.start].iter().zip(&before).any(|(a, b)| a != b), "the mean's weights learned");
        (seen, after.to_vec())
    };
    for base in [config(), recurrent_config()] {
        let init = base.ppo.log_std_init;
        let last = init - 2.0;
        let mut ends = Vec::new();
        for threads in [1, 2] {
            let (seen, params) = run(base.clone(), Some(last), threads);
            for (k, (log_std, mean_std)) in seen.iter().enumerate() {
                let want = (init + (last - init) * ((k + 1) as f64 * 512.0 / 4_096.0)) as f32;
                assert_eq!(log_std, &vec![want; 4], "update {k} on {threads} thread(s)");
                assert!((mean_std - f64::from(want.exp())).abs() < 1e-6, "update {k}: {mean_std}");
            }
            ends.push(params);
        }
        assert_eq!(ends[0], ends[1], "one thread and two give the same bits");
        let (learned, _) = run(base.clone(), None, 1);
        assert!(learned[3].0.iter().any(|s| *s != init as f32), "the control's log_std moves: {:?}", learned[3].0);
    }
}

#[test]
fn critic_only_inputs_never_reach_the_policy() {
    let mut config = config();
    config.obs.critic_actuator_noise = true;
    config.ppo.learning_rate = 3e-3;
    let critic = config.obs.critic_inputs();
    assert_eq!(critic, 7..11);
    let mut learner = Learner::new(&config);
    let first_value_layer = |l: &Learner| l.agent().value.params()[..32 * 11].to_vec();
    let value_before = first_value_layer(&learner);
    assert!(learner.agent().policy.is_blind_to(critic.clone()));
    for _ in 0..3 {
        let chunks = [chunk(&learner, 0, learner.version()), chunk(&learner, 1, learner.version())];
        learner.update(&chunks).expect("update");
    }
    let policy = &learner.agent().policy;
    assert!(policy.is_blind_to(critic.clone()), "a critic-only weight moved");
    assert!(!policy.is_blind_to(0..7), "the policy's own inputs did learn");
    // The value net does read them: its weights on them moved.
    let value_after = first_value_layer(&learner);
    let moved = (0..32).any(|j| critic.clone().any(|i| value_after[j * 11 + i] != value_before[j * 11 + i]));
    assert!(moved, "the value net's critic-only weights did not learn");
    // And the policy's output ignores whatever they hold.
    let mut policy = policy.clone();
    let obs: Vec<f32> = (0..11).map(|i| 0.1 * i as f32).collect();
    let mut noisy = obs.clone();
    noisy[7..].copy_from_slice(&[0.9, -0.4, 3.0, -7.0]);
    let (mut a, mut b) = ([0.0; 4], [0.0; 4]);
    policy.act_deterministic(&obs, &mut a);
    policy.act_deterministic(&noisy, &mut b);
    assert_eq!(a, b);
}

#[test]
fn whole_batch_advantage_normalisation() {
    let mut adv = vec![1.0f32, 2.0, 3.0, 6.0];
    normalize_advantages(&mut adv);
    // mean 3, sample std sqrt(14/3).
    let std = (14.0f64 / 3.0).sqrt();
    for (a, x) in adv.iter().zip([1.0, 2.0, 3.0, 6.0]) {
        assert!((f64::from(*a) - (x - 3.0) / std).abs() < 1e-6, "{adv:?}");
    }
    let mut one = vec![5.0f32];
    normalize_advantages(&mut one);
    assert_eq!(one, [0.0]);

    // With one minibatch per epoch the two scopes normalise the same
    // samples, so they agree up to rounding; with 32-sample minibatches
    // they differ.
    let run = |scope: AdvNormScope, minibatch: usize| {
        let mut config = config();
        config.ppo.adv_norm_scope = scope;
        config.ppo.minibatch_size = minibatch;
        let mut learner = Learner::new(&config);
        for _ in 0..2 {
            let chunks = [chunk(&learner, 0, learner.version())];
            learner.update(&chunks).expect("update");
        }
        learner.agent().policy.params().to_vec()
    };
    let whole = 4 * 64;
    let (a, b) = (run(AdvNormScope::Minibatch, whole), run(AdvNormScope::Batch, whole));
    let diff = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(diff < 1e-5, "one minibatch: scopes differ by {diff}");
    let (a, b) = (run(AdvNormScope::Minibatch, 32), run(AdvNormScope::Batch, 32));
    let diff = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(diff > 1e-4, "32-sample minibatches: scopes agree ({diff})");
}

#[test]
fn bad_chunks_are_refused_and_change_nothing() {
    let config = config();
    let mut learner = Learner::new(&config);
    let before = learner.agent().policy.params().to_vec();
    let future = chunk(&learner, 0, 5);
    let err = learner.update(&[future]).expect_err("future version refused").to_string();
    assert!(err.contains("future"), "{err}");
    let mut short = chunk(&learner, 0, 0);
    short.rewards.pop();
    assert!(learner.update(&[short]).expect_err("bad shape refused").to_string().contains("rewards"));
    let mut nan = chunk(&learner, 0, 0);
    nan.obs[10] = f32::NAN;
    assert!(learner.update(&[nan]).expect_err("NaN refused").to_string().contains("not finite"));
    assert_eq!(learner.agent().policy.params(), &before[..]);
    assert_eq!((learner.version(), learner.global_step()), (0, 0));
}

#[test]
fn repeated_updates_fit_the_value_and_follow_the_advantage() {
    let mut config = config();
    config.ppo.learning_rate = 3e-3;
    config.ppo.anneal_lr = false;
    let mut learner = Learner::new(&config);
    let first = learner.update(&[chunk(&learner, 0, 0)]).expect("update");
    let mut last = first;
    for _ in 0..30 {
        let c = chunk(&learner, 0, learner.version());
        last = learner.update(&[c]).expect("update");
    }
    assert!(last.value_loss < 0.5 * first.value_loss, "{} -> {}", first.value_loss, last.value_loss);
    // Rewards penalise motor 1's duty: its mean action must fall.
    let obs = vec![0.0f32; OBS_DIM];
    let (mut a0, mut a1) = ([0.0f32; ACT_DIM], [0.0f32; ACT_DIM]);
    Learner::new(&config).agent().policy.clone().act_deterministic(&obs, &mut a0);
    learner.agent().policy.clone().act_deterministic(&obs, &mut a1);
    assert!(a1[0] < a0[0], "{a0:?} -> {a1:?}");
}

#[test]
fn learning_rate_anneals_linearly_to_zero() {
    let mut config = config();
    config.run.total_steps = 4 * 4 * 64;
    let mut learner = Learner::new(&config);
    let mut lrs = Vec::new();
    for _ in 0..4 {
        let c = chunk(&learner, 0, learner.version());
        lrs.push(learner.update(&[c]).expect("update").learning_rate);
    }
    for (lr, frac) in lrs.iter().zip([1.0, 0.75, 0.5, 0.25]) {
        assert!((lr - 1e-4 * frac).abs() < 1e-12, "{lrs:?}");
    }
}

#[test]
fn a_partial_batch_does_not_raise_the_learning_rate() {
    // Two actors' chunks per update; in the second update one is missing.
    let mut config = config();
    config.run.total_steps = 4 * 4 * 64 * 2;
    let mut learner = Learner::new(&config);
    let full = [chunk(&learner, 0, 0), chunk(&learner, 1, 0)];
    learner.update(&full).expect("update");
    let partial = learner.update(&[chunk(&learner, 0, 1)]).expect("update").learning_rate;
    // 512 of 2048 steps are done: frac = 0.75, whatever the batch size.
    assert!((partial - 0.75e-4).abs() < 1e-12, "{partial}");
}

#[test]
fn a_diverging_update_restores_every_parameter() {
    for threads in [1, 2] {
        a_diverging_update_restores_every_parameter_on(threads);
    }
}

fn a_diverging_update_restores_every_parameter_on(threads: usize) {
    let config = config();
    let mut learner = Learner::new(&config);
    learner.set_threads(threads);
    let before = (learner.agent().policy.params().to_vec(), learner.agent().value.params().to_vec());
    let mut c = chunk(&learner, 0, 0);
    // Finite but huge: the loss overflows to infinity a few minibatches in.
    c.rewards[7] = 3e38;
    let err = learner.update(&[c]).expect_err("diverges").to_string();
    assert!(err.contains("diverged"), "{err}");
    assert_eq!(learner.agent().policy.params(), &before.0[..]);
    assert_eq!(learner.agent().value.params(), &before.1[..]);
    assert_eq!(learner.agent().adam_policy.step, 0);
    assert_eq!((learner.version(), learner.global_step()), (0, 0));
    // And it can still train on good data.
    let good = chunk(&learner, 0, 0);
    learner.update(&[good]).expect("update");
}

/// The next-state values `assemble` feeds GAE: V(obs[t+1]) inside an
/// episode, V(final_obs) after a truncation (also at the chunk's last
/// step, where next_obs is already the reset observation), V(next_obs)
/// after a last step that continues.
#[test]
fn assemble_bootstraps_from_the_right_observations() {
    let mut config = config();
    config.ppo.num_steps = 4;
    config.ppo.minibatch_size = 2;
    let mut learner = Learner::new(&config);
    let obs: Vec<f32> = (0..4 * OBS_DIM).map(|k| (k as f32 * 0.37).sin()).collect();
    let fin1 = vec![0.7f32; OBS_DIM];
    let fin3 = vec![-0.4f32; OBS_DIM];
    let next = [0.9f32; OBS_DIM];
    let mut obs_stats = ObsStats::new(OBS_DIM);
    obs.chunks_exact(OBS_DIM).for_each(|o| obs_stats.push(o));
    let rewards = vec![-0.5f32, -0.25, -1.0, -0.125];
    let mk = |truncated_last: bool| TrajectoryChunk {
        actor_id: 0,
        policy_version: 0,
        num_envs: 1,
        num_steps: 4,
        obs_dim: OBS_DIM,
        obs: obs.clone(),
        actions: vec![0.5; 4 * ACT_DIM],
        logprobs: vec![0.0; 4],
        rewards: rewards.clone(),
        terminated: vec![false; 4],
        truncated: vec![false, true, false, truncated_last],
        next_obs: next.to_vec(),
        final_obs: if truncated_last { vec![(1, fin1.to_vec()), (3, fin3.to_vec())] } else { vec![(1, fin1.to_vec())] },
        obs_stats: obs_stats.clone(),
        episodes: Vec::new(),
        state_dim: 0,
        initial_states: Vec::new(),
    };
    for truncated_last in [true, false] {
        let chunk = mk(truncated_last);
        let v = |o: &[f32]| {
            let mut out = [0.0f32];
            learner.agent.value.clone().forward(o, &mut out);
            f64::from(out[0])
        };
        let values: Vec<f64> = (0..4).map(|t| v(&obs[t * OBS_DIM..(t + 1) * OBS_DIM])).collect();
        let next_values = [values[1], v(&fin1), values[3], if truncated_last { v(&fin3) } else { v(&next) }];
        let (g, l) = (0.99f64, 0.95f64);
        let delta: Vec<f64> = (0..4).map(|t| f64::from(rewards[t]) * 0.1 + g * next_values[t] - values[t]).collect();
        // Episodes: steps 0-1 (truncated at 1) and 2-3.
        let want = [delta[0] + g * l * delta[1], delta[1], delta[2] + g * l * delta[3], delta[3]];
        learner.assemble(std::slice::from_ref(&chunk), 0.99, 0.95, 0.1);
        for t in 0..4 {
            let got = f64::from(learner.batch.b_advantages[t]);
            assert!((got - want[t]).abs() < 1e-5, "truncated_last {truncated_last}, t {t}: {got} vs {}", want[t]);
        }
    }
}

#[test]
fn explained_variance_matches_closed_form() {
    assert!((explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
    assert!(explained_variance(&[0.0; 3], &[1.0, 2.0, 3.0]).abs() < 1e-12);
    assert!(explained_variance(&[0.0; 2], &[1.0, 1.0]).is_nan());
}

/// Trains `one` (1 thread) and `two` on the same 3 chunks and checks
/// that they end with the same bits.
fn same_bits(mut one: Learner, mut two: Learner) -> Learner {
    one.set_threads(1);
    two.set_threads(2);
    assert_eq!((one.threads(), two.threads()), (1, 2));
    for version in 0..3 {
        let c = chunk(&one, 0, version);
        let (s1, s2) = (one.update(std::slice::from_ref(&c)).expect("update"), two.update(&[c]).expect("update"));
        assert_eq!(s1, s2);
        assert!(s1.grad_norm > 0.0 && s1.value_loss > 0.0);
    }
    let (a, b) = (one.agent(), two.agent());
    assert_eq!(a.policy.params(), b.policy.params());
    assert_eq!(a.value.params(), b.value.params());
    assert_eq!((&a.adam_policy, &a.adam_value), (&b.adam_policy, &b.adam_value));
    assert_eq!(one.split_updates(), 0);
    two
}

#[test]
fn two_threads_give_the_same_bits_as_one() {
    let config = config();
    let mut two = Learner::new(&config);
    two.set_split_fallback(false, None);
    let two = same_bits(Learner::new(&config), two);
    assert_eq!(two.split_updates(), 3, "every update ran on two threads");
}

#[test]
fn two_threads_that_fall_back_to_one_part_way_give_the_same_bits() {
    let config = config();
    // Each update has 5 epochs of 8 minibatches: fall back in the
    // first epoch, at the first minibatch of the second, and before the
    // first minibatch.
    for at in [3, 8, 0] {
        let mut two = Learner::new(&config);
        two.set_split_fallback(false, Some(at));
        let two = same_bits(Learner::new(&config), two);
        assert_eq!(two.split_updates(), 0, "fallback at {at}");
        // After the first fallback the next 2 updates ran on one
        // thread, so only one update tried two.
        assert_eq!((two.split_failures, two.split_backoff), (1, 0), "fallback at {at}");
    }
    // A target KL that stops the epochs early, on two threads.
    let mut early = config.clone();
    early.ppo.target_kl = Some(1e-9);
    let mut two = Learner::new(&early);
    two.set_split_fallback(false, None);
    let two = same_bits(Learner::new(&early), two);
    assert_eq!(two.split_updates(), 3);
}

#[test]
fn resumes_from_a_checkpoint_exactly() {
    let config = config();
    let mut a = Learner::new(&config);
    let c0 = chunk(&a, 0, 0);
    a.update(&[c0]).expect("update");
    let bytes = a.checkpoint("t").to_bytes().expect("serialises");
    let mut b = Learner::from_checkpoint(&Checkpoint::from_bytes(&bytes).expect("verifies")).expect("loads");
    assert_eq!((b.version(), b.global_step(), b.updates()), (a.version(), a.global_step(), a.updates()));
    let c1 = chunk(&a, 0, 1);
    let sa = a.update(std::slice::from_ref(&c1)).expect("update");
    let sb = b.update(&[c1]).expect("update");
    assert_eq!(sa, sb);
    assert_eq!(a.agent().policy.params(), b.agent().policy.params());
}

/// With a step size too small to move the policy, the learner's
/// log-probabilities of a chunk's actions are the ones the actor logged:
/// the ratio is 1 on every minibatch of every epoch, so PPO's `approx_kl`
/// is 0 and nothing is clipped. For a recurrent policy this holds only if
/// the learner replays each segment from the state the actor stored at its
/// start and resets it where the actor did; a chunk whose stored states
/// are off shows it.
#[test]
fn the_learner_recomputes_the_actors_log_probabilities() {
    for recurrent in [false, true] {
        let mut config = if recurrent { recurrent_config() } else { config() };
        config.ppo.learning_rate = 1e-12;
        config.ppo.anneal_lr = false;
        let mut learner = Learner::new(&config);
        let c = chunk(&learner, 0, 0);
        let stats = learner.update(std::slice::from_ref(&c)).expect("update");
        assert!(stats.approx_kl.abs() < 1e-7, "recurrent {recurrent}: approx_kl {}", stats.approx_kl);
        assert_eq!(stats.clipfrac, 0.0, "recurrent {recurrent}");
        if recurrent {
            let mut off = c.clone();
            off.initial_states.iter_mut().for_each(|h| *h += 0.5);
            let mut learner = Learner::new(&config);
            let stats = learner.update(&[off]).expect("update");
            assert!(stats.approx_kl > 1e-5, "a wrong stored state went unseen: approx_kl {}", stats.approx_kl);
        }
    }
}
