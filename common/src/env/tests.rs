//! Environment behaviour: validation, determinism, episodes, observations,
//! rewards and the vectorised path against the single one.

use super::*;
use crate::config::Config;
use crate::task::Suite;

fn quiet_config() -> Config {
    let mut c = Config::default();
    c.actuator_noise.enabled = false;
    c
}

fn some_actions(n: usize, k: usize) -> Vec<f32> {
    (0..n * ACT_DIM).map(|j| (((j * 7 + k * 13) % 17) as f32) / 16.0).collect()
}

#[test]
fn non_finite_action_is_rejected_and_changes_nothing() {
    let config = Config::default();
    let mut env = VecEnv::new(&config, &[1, 2, 3]);
    let mut twin = env.clone();
    env.step(&some_actions(3, 0)).expect("finite actions step");
    twin.step(&some_actions(3, 0)).expect("finite actions step");
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut actions = some_actions(3, 1);
        actions[6] = bad;
        let err = env.step(&actions).unwrap_err();
        assert!(matches!(err, Error::NonFiniteAction { env: 1, motor: 2, .. }), "{err}");
    }
    let err = env.step(&[0.5; 11]).unwrap_err();
    assert!(matches!(err, Error::ActionShape { expected: 12, got: 11, .. }), "{err}");
    // The rejected calls consumed no randomness and moved no state: the env
    // continues exactly like its twin that never saw them.
    for k in 1..50 {
        env.step(&some_actions(3, k)).expect("step");
        twin.step(&some_actions(3, k)).expect("step");
        assert_eq!(env.obs(), twin.obs());
        assert_eq!(env.rewards(), twin.rewards());
    }
}

fn run(config: &Config, seeds: &[u64], steps: usize) -> Vec<f32> {
    let mut env = VecEnv::new(config, seeds);
    let mut out = env.obs().to_vec();
    for k in 0..steps {
        env.step(&some_actions(seeds.len(), k)).expect("step");
        out.extend_from_slice(env.obs());
        out.extend_from_slice(env.rewards());
    }
    out
}

/// §7.8: same seed, same trajectory bit for bit; different seed, different.
#[test]
fn same_seed_same_trajectory_different_seed_different() {
    let mut config = Config::default();
    config.sim.gyro = crate::noise::GyroNoise::adis16448();
    let a = run(&config, &[5, 6], 1500);
    let b = run(&config, &[5, 6], 1500);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    let c = run(&config, &[5, 7], 1500);
    assert_ne!(a, c);
}

#[test]
fn vectorised_batch_equals_single_environments() {
    // 7 environments: one block of LANES = 4 and a tail of 3.
    let config = Config::default();
    let seeds: Vec<u64> = (10..17).collect();
    let mut batch = VecEnv::new(&config, &seeds);
    let mut singles: Vec<Env> = seeds.iter().map(|s| Env::new(&config, *s)).collect();
    for k in 0..1200 {
        let actions = some_actions(seeds.len(), k);
        batch.step(&actions).expect("step");
        for (e, env) in singles.iter_mut().enumerate() {
            let a: [f32; 4] = actions[e * 4..e * 4 + 4].try_into().expect("four actions");
            let step = env.step(a).expect("step");
            assert_eq!(step.reward.to_bits(), batch.rewards()[e].to_bits());
            assert_eq!(&env.observation()[..], &batch.obs()[e * OBS_DIM..(e + 1) * OBS_DIM]);
            assert_eq!(step.truncated, batch.truncated()[e]);
        }
    }
}

#[test]
fn episodes_truncate_at_their_length_and_reset() {
    let config = quiet_config();
    let mut env = VecEnv::new(&config, &[3]);
    assert_eq!(env.episode_steps(), 1000);
    for k in 1..=1000u32 {
        env.step(&[0.8, 0.2, 0.3, 0.9]).expect("step");
        assert_eq!(env.info()[0].step_in_episode, k);
        assert!(!env.terminated()[0]);
        assert_eq!(env.truncated()[0], k == 1000);
    }
    // The last observation went to final_obs; the env restarted from rest.
    let final_obs = env.final_obs()[..OBS_DIM].to_vec();
    assert!(final_obs[3..].iter().any(|w| *w > 0.1), "{final_obs:?}");
    assert_eq!(&env.obs()[3..OBS_DIM], &[0.0; 4]);
    assert_eq!(env.omega_rad_s(0), [0.0; 3]);
    env.step(&[0.5; 4]).expect("step");
    assert_eq!(env.info()[0].step_in_episode, 1);
}

#[test]
fn rate_limit_terminates_without_truncating() {
    let mut config = quiet_config();
    config.task.terminate_above_rate_rad_s = Some(2.0);
    let mut env = Env::new(&config, 1);
    // Motors 1 and 4 full, 2 and 3 off: roll right until the limit.
    let mut ended = None;
    for k in 1..=1000 {
        let step = env.step([1.0, 0.0, 0.0, 1.0]).expect("step");
        if step.terminated || step.truncated {
            ended = Some((k, step));
            break;
        }
    }
    let (k, step) = ended.expect("the roll rate passes 2 rad/s within the episode");
    assert!(step.terminated && !step.truncated);
    assert!(k < 1000);
    assert!(step.info.omega_rad_s[0] > 2.0);
}

#[test]
fn observation_is_rate_error_and_normalised_rotor_speed() {
    let config = quiet_config();
    let mut env = Env::new(&config, 8);
    let target = env.target_rad_s();
    let obs0 = env.observation();
    for a in 0..3 {
        assert_eq!(obs0[a], target[a] as f32);
    }
    let step = env.step([0.9, 0.1, 0.4, 0.6]).expect("step");
    let omega = env.omega_rad_s();
    let rotor = env.rotor_rad_s();
    for a in 0..3 {
        assert_eq!(step.obs[a], (target[a] - omega[a]) as f32);
    }
    for i in 0..4 {
        assert_eq!(step.obs[3 + i], (rotor[i] / 1100.0) as f32);
    }
    // Without actuator noise the applied duty is the (clipped) action.
    assert_eq!(step.info.applied_action, [0.9f32, 0.1, 0.4, 0.6].map(f64::from));
    let step = env.step([1.7, -0.3, 0.5, 0.5]).expect("step");
    assert_eq!(step.info.applied_action[0], 1.0);
    assert_eq!(step.info.applied_action[1], 0.0);
}

#[test]
fn reward_is_the_configured_formula_of_the_step() {
    for kind in [RewardKind::Eeac, RewardKind::Gymfc] {
        let mut config = quiet_config();
        config.reward.kind = kind;
        config.reward.alpha = 3.0;
        let mut env = Env::new(&config, 4);
        for k in 0..20 {
            let step = env.step(some_actions(1, k).try_into().expect("four")).expect("step");
            let i = step.info;
            let err: [f64; 3] = std::array::from_fn(|a| i.target_rad_s[a] - i.omega_rad_s[a]);
            let terms =
                reward::eeac_terms(err, &i.rotor_before_rad_s, &i.rotor_after_rad_s, 1100.0, std::f64::consts::TAU);
            let want = match kind {
                RewardKind::Eeac => reward::eeac(terms, 3.0),
                RewardKind::Gymfc => reward::gymfc(err),
            };
            assert_eq!(step.reward, want as f32);
            assert_eq!(i.reward_eeac, reward::eeac(terms, 3.0));
        }
    }
}

#[test]
fn actuator_noise_perturbs_the_applied_duty() {
    let config = Config::default();
    let mut env = Env::new(&config, 2);
    let mut max_offset = 0.0f64;
    for _ in 0..1000 {
        let step = env.step([0.5; 4]).expect("step");
        for u in step.info.applied_action {
            assert!((0.0..=1.0).contains(&u));
            max_offset = max_offset.max((u - 0.5).abs());
        }
    }
    // The OU state after 1000 steps has a standard deviation of about 0.53
    // (σ²/(2θ)·(1 − e^{−2θ·dt·n}) with the paper's values): over four motors
    // the largest offset from 0.5 is large.
    assert!(max_offset > 0.2, "{max_offset}");
}

#[test]
fn step_suite_changes_targets_at_the_configured_steps() {
    let mut config = quiet_config();
    config.task.suite = Suite::Step;
    let mut env = Env::new(&config, 12);
    assert_eq!(env.episode_steps(), 5000);
    let mut targets = vec![env.target_rad_s()];
    for k in 1..=5000u32 {
        let before = env.target_rad_s();
        let step = env.step([0.5; 4]).expect("step");
        assert_eq!(step.info.target_rad_s, before, "a step is scored against the target it aimed at");
        if k == 750 || k == 3750 {
            let after = env.target_rad_s();
            assert_ne!(after, before);
            // The observation after the change already shows the new target.
            assert_eq!(step.obs[0], (after[0] - step.info.omega_rad_s[0]) as f32);
            targets.push(after);
        } else if k < 5000 {
            assert_eq!(env.target_rad_s(), before, "no change at step {k}");
        }
    }
    assert_eq!(targets.len(), 3);
}

#[test]
fn free_mode_environment_falls_without_thrust() {
    let mut config = quiet_config();
    config.sim.mode = SimMode::Free;
    let mut env = VecEnv::new(&config, &[1, 2]);
    for _ in 0..500 {
        env.step(&[0.0; 8]).expect("step");
    }
    let s = env.free_state(1).expect("free mode keeps full state");
    assert!((s.position_m.z - 0.5 * 9.80665 * 0.25).abs() < 1e-9, "{}", s.position_m.z);
    assert!(VecEnv::new(&quiet_config(), &[1]).free_state(0).is_none());
}

#[test]
fn idle_start_option_spins_rotors_at_reset() {
    let mut config = quiet_config();
    config.task.initial_rotor_speed_fraction = 0.25;
    let env = Env::new(&config, 1);
    assert_eq!(env.rotor_rad_s(), [275.0; 4]);
    assert_eq!(env.observation()[3], 0.25);
}
