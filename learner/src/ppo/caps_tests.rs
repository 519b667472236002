//! Tests of the CAPS regulariser inside the update: the pairs `assemble`
//! builds, the same bits on one thread and two, and that the temporal term
//! does smooth the policy it trains.

use super::*;

use eeac_common::obs_norm::ObsStats;

/// A small run of the paper's observation with the given CAPS weights.
fn config(temporal: f64, spatial: f64) -> Config {
    let mut c = Config::default();
    c.ppo.num_steps = 16;
    c.ppo.minibatch_size = 16;
    c.run.total_steps = 100_000;
    c.ppo.caps_temporal_weight = temporal;
    c.ppo.caps_spatial_weight = spatial;
    c
}

/// A chunk of `n` environments: observations from a fixed pattern (with
/// the step index in it, so consecutive steps differ), fixed actions
/// with the log-probabilities the current policy gives them, environment 0 ending by termination at step
/// 2 and environment 1 truncated at step 5.
fn chunk(learner: &Learner, version: u64) -> TrajectoryChunk {
    let d = learner.config().obs.dim();
    let (n, t) = (3, learner.config().ppo.num_steps);
    let obs: Vec<f32> = (0..n * t * d).map(|k| ((k * 29 + k / d) % 97) as f32 / 48.0 - 1.0).collect();
    let actions: Vec<f32> = (0..n * t * ACT_DIM).map(|k| ((k * 11) % 19) as f32 / 18.0).collect();
    let mut policy = learner.agent().policy.clone();
    let mut logprobs = vec![0.0; n * t];
    policy.log_prob(&obs, &actions, &mut logprobs);
    let rewards = (0..n * t).map(|i| -actions[i * ACT_DIM]).collect();
    let terminated: Vec<bool> = (0..n * t).map(|i| i == 2 * n).collect();
    let truncated: Vec<bool> = (0..n * t).map(|i| i == 5 * n + 1).collect();
    let mut obs_stats = ObsStats::new(d);
    obs.chunks_exact(d).for_each(|o| obs_stats.push(o));
    TrajectoryChunk {
        actor_id: 0,
        policy_version: version,
        num_envs: n,
        num_steps: t,
        obs_dim: d,
        obs,
        actions,
        logprobs,
        rewards,
        terminated,
        truncated,
        next_obs: (0..n * d).map(|k| k as f32 / 10.0).collect(),
        final_obs: vec![((5 * n + 1) as u32, vec![0.3; d])],
        obs_stats,
        episodes: Vec::new(),
        state_dim: 0,
        initial_states: Vec::new(),
    }
}

#[test]
fn the_temporal_pairs_follow_each_environment_and_stop_at_episode_ends() {
    let mut learner = Learner::new(&config(1.0, 0.0));
    let c = chunk(&learner, 0);
    learner.assemble(std::slice::from_ref(&c), 0.99, 0.95, 0.1);
    let (n, t, d) = (c.num_envs, c.num_steps, c.obs_dim);
    let b = &learner.batch;
    assert_eq!((b.b_next_obs.len(), b.b_next_valid.len()), (n * t * d, n * t));
    for step in 0..t {
        for e in 0..n {
            let i = step * n + e;
            let ended = (step, e) == (2, 0) || (step, e) == (5, 1);
            assert_eq!(b.b_next_valid[i], if ended { 0.0 } else { 1.0 }, "step {step}, env {e}");
            let want =
                if step + 1 < t { &c.obs[(i + n) * d..(i + n + 1) * d] } else { &c.next_obs[e * d..(e + 1) * d] };
            assert_eq!(&b.b_next_obs[i * d..(i + 1) * d], want, "step {step}, env {e}");
        }
    }
    // Off, the buffers stay empty.
    let mut off = Learner::new(&config(0.0, 0.5));
    off.assemble(std::slice::from_ref(&c), 0.99, 0.95, 0.1);
    assert!(off.batch.b_next_obs.is_empty() && off.batch.b_next_valid.is_empty());
}

#[test]
fn caps_updates_give_the_same_bits_on_one_thread_and_two() {
    let config = config(0.5, 0.5);
    let (mut one, mut two) = (Learner::new(&config), Learner::new(&config));
    one.set_threads(1);
    two.set_threads(2);
    two.set_split_fallback(false, None);
    for version in 0..3 {
        let c = chunk(&one, version);
        let s1 = one.update(std::slice::from_ref(&c)).expect("update");
        let s2 = two.update(&[c]).expect("update");
        assert_eq!(s1, s2);
        assert!(s1.caps_temporal > 0.0 && s1.caps_spatial > 0.0, "{s1:?}");
    }
    assert_eq!(two.split_updates(), 3, "every update ran on two threads");
    assert_eq!(one.agent().policy.params(), two.agent().policy.params());
    assert_eq!(one.agent().value.params(), two.agent().value.params());
}

#[test]
fn the_regulariser_acts_only_when_on() {
    let (mut off, mut on) = (Learner::new(&config(0.0, 0.0)), Learner::new(&config(2.0, 0.0)));
    let c = chunk(&off, 0);
    let s_off = off.update(std::slice::from_ref(&c)).expect("update");
    let s_on = on.update(&[c]).expect("update");
    assert_eq!((s_off.caps_temporal, s_off.caps_spatial), (0.0, 0.0));
    assert!(s_on.caps_temporal > 0.0 && s_on.caps_spatial == 0.0);
    assert_ne!(off.agent().policy.params(), on.agent().policy.params());
}

#[test]
fn a_heavy_temporal_term_smooths_the_policy_it_trains() {
    // The mean distance between consecutive mean actions of the chunk's
    // episodes, measured with the policy's own deterministic action.
    let roughness = |learner: &Learner, c: &TrajectoryChunk| -> f64 {
        let mut policy = learner.agent().policy.clone();
        let mut mean = vec![0.0f32; c.steps() * ACT_DIM];
        policy.act_deterministic(&c.obs, &mut mean);
        let (n, mut total) = (c.num_envs, 0.0);
        for i in 0..c.steps() - n {
            let a = &mean[i * ACT_DIM..(i + 1) * ACT_DIM];
            let b = &mean[(i + n) * ACT_DIM..(i + n + 1) * ACT_DIM];
            total += a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>().sqrt();
        }
        total
    };
    let mut results = Vec::new();
    for weight in [0.0, 5.0] {
        let mut config = config(weight, 0.0);
        config.ppo.learning_rate = 3e-3;
        let mut learner = Learner::new(&config);
        let c = chunk(&learner, 0);
        for _ in 0..10 {
            let c = chunk(&learner, learner.version());
            learner.update(&[c]).expect("update");
        }
        results.push(roughness(&learner, &c));
    }
    assert!(results[1] < 0.5 * results[0], "roughness without CAPS {}, with {}", results[0], results[1]);
}
