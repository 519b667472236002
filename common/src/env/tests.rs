//! Environment behaviour: validation, determinism, episodes, observations,
//! rewards and the vectorised path against the single one.

use super::*;
use crate::config::Config;
use crate::dynamics::SimMode;
use crate::observation::{BASE_OBS_DIM, ObsConfig};
use crate::task::{Schedule, Suite};

/// Observation width of the paper's configuration.
const OBS_DIM: usize = BASE_OBS_DIM;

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
            assert_eq!(env.observation(), &batch.obs()[e * OBS_DIM..(e + 1) * OBS_DIM]);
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

fn suite_config(suite: Suite) -> Config {
    let mut c = quiet_config();
    c.task.suite = suite;
    c
}

fn extended_config(obs: ObsConfig) -> Config {
    let mut c = quiet_config();
    c.obs = obs;
    c
}

#[test]
fn hold_suite_changes_at_its_own_times() {
    let config = suite_config(Suite::Hold);
    let schedule = Schedule::new(&config.task, config.sim.dt_s);
    assert_eq!((schedule.episode_steps, schedule.change_steps.clone()), (8000, vec![1300, 4100, 6200]));
    let mut env = Env::new(&config, 4);
    let mut changes = Vec::new();
    let mut last = env.target_rad_s();
    for k in 1..=8000u32 {
        env.step([0.5; 4]).expect("step");
        if env.target_rad_s() != last && k < 8000 {
            changes.push(k);
            last = env.target_rad_s();
        }
    }
    assert_eq!(changes, vec![1300, 4100, 6200]);
}

/// Steps of one `cont` episode after which the target changed.
fn cont_change_steps(seed: u64) -> (Vec<u32>, Vec<[f64; 3]>) {
    let config = suite_config(Suite::Cont);
    let mut env = VecEnv::new(&config, &[seed]);
    assert_eq!(env.episode_steps(), 5000);
    let (mut changes, mut targets) = (Vec::new(), vec![env.target_rad_s(0)]);
    for k in 1..5000u32 {
        env.step(&[0.5; 4]).expect("step");
        assert_eq!(env.info()[0].target_rad_s, *targets.last().expect("one target"), "step {k} scored the old target");
        if env.target_rad_s(0) != *targets.last().expect("one target") {
            changes.push(k);
            targets.push(env.target_rad_s(0));
        }
    }
    (changes, targets)
}

#[test]
fn cont_suite_redraws_targets_after_holds_inside_their_bounds() {
    let mut holds = Vec::new();
    for seed in 0..20 {
        let (changes, targets) = cont_change_steps(seed);
        // Holds of 100 to 1000 steps: at least four changes in 5000 steps.
        assert!(changes.len() >= 4, "seed {seed}: {changes:?}");
        let mut last = 0;
        for c in &changes {
            holds.push(c - last);
            last = *c;
        }
        for t in targets {
            assert!(t.iter().all(|v| v.abs() <= std::f64::consts::TAU), "{t:?}");
        }
    }
    assert!(holds.iter().all(|h| (100..=1000).contains(h)), "{holds:?}");
    // Uniform in [100, 1000]: the mean is near 550 and both ends are met.
    let mean = holds.iter().sum::<u32>() as f64 / holds.len() as f64;
    assert!((450.0..650.0).contains(&mean), "mean hold {mean} over {}", holds.len());
    assert!(holds.iter().any(|h| *h < 250) && holds.iter().any(|h| *h > 850), "{holds:?}");
    // The same seed gives the same draws; another seed others.
    assert_eq!(cont_change_steps(3), cont_change_steps(3));
    assert_ne!(cont_change_steps(3).0, cont_change_steps(4).0);
}

#[test]
fn cont_suite_starts_from_rest_or_from_random_rotor_speeds_and_rates() {
    let config = suite_config(Suite::Cont);
    let omega_max = config.sim.airframe.max_rotor_speed_rad_s;
    let env = VecEnv::new(&config, &(0..400).collect::<Vec<u64>>());
    let mut from_rest = 0;
    for e in 0..env.len() {
        let (rotor, omega) = (env.rotor_rad_s(e), env.omega_rad_s(e));
        if rotor == [0.0; 4] && omega == [0.0; 3] {
            from_rest += 1;
        } else {
            assert!(rotor.iter().all(|w| (0.0..=omega_max).contains(w)), "{rotor:?}");
            assert!(omega.iter().all(|w| w.abs() <= 3.0), "{omega:?}");
            assert!(rotor.iter().any(|w| *w > 0.0) && omega.iter().any(|w| *w != 0.0));
        }
        // The first observation shows the start state.
        assert_eq!(env.obs()[e * OBS_DIM + 3], (rotor[0] / omega_max) as f32);
    }
    // Probability 1/2 of 400: within five standard deviations (10).
    assert!((150..=250).contains(&from_rest), "{from_rest} of 400 from rest");
    // Other suites always start from rest.
    let ep = VecEnv::new(&quiet_config(), &(0..50).collect::<Vec<u64>>());
    assert!((0..50).all(|e| ep.rotor_rad_s(e) == [0.0; 4] && ep.omega_rad_s(e) == [0.0; 3]));
}

#[test]
fn error_integral_is_the_clamped_sum_of_measured_errors() {
    let limit = 0.05;
    let config = extended_config(ObsConfig { error_integral: true, integral_limit_rad: limit, ..Default::default() });
    let mut env = Env::new(&config, 9);
    assert_eq!(env.obs_dim(), 10);
    assert_eq!(&env.observation()[7..10], &[0.0; 3]);
    let mut reference = [0.0f64; 3];
    let mut clamped = false;
    for k in 0..999 {
        let step = env.step(some_actions(1, k).try_into().expect("four actions")).expect("step");
        for a in 0..3 {
            let error = step.info.target_rad_s[a] - step.info.gyro_rad_s[a];
            reference[a] = (reference[a] + error * 0.001).clamp(-limit, limit);
            clamped |= reference[a].abs() == limit;
            assert_eq!(step.obs[7 + a], reference[a] as f32, "step {k} axis {a}");
            assert_eq!(step.obs[a], error as f32);
        }
    }
    assert!(clamped, "the anti-windup clamp was never reached");
    // The integral starts again at zero with the next episode.
    env.step([0.5; 4]).expect("last step");
    assert_eq!(&env.observation()[7..10], &[0.0; 3]);
}

#[test]
fn a_band_integrates_an_axis_only_while_its_error_is_inside_it() {
    let (limit, band) = (0.2, 1.0);
    let obs = ObsConfig {
        error_integral: true,
        integral_limit_rad: limit,
        integral_band_rad_s: Some(band),
        ..Default::default()
    };
    let mut env = Env::new(&extended_config(obs), 9);
    let mut reference = [0.0f64; 3];
    let (mut held, mut moved) = (0, 0);
    for k in 0..999 {
        let step = env.step(some_actions(1, k).try_into().expect("four actions")).expect("step");
        for a in 0..3 {
            let error = step.info.target_rad_s[a] - step.info.gyro_rad_s[a];
            if error.abs() <= band {
                reference[a] = (reference[a] + error * 0.001).clamp(-limit, limit);
                moved += 1;
            } else {
                held += 1;
            }
            assert_eq!(step.obs[7 + a], reference[a] as f32, "step {k} axis {a}");
        }
    }
    assert!(held > 0 && moved > 0, "the band held {held} and let through {moved} axis-steps");
}

#[test]
fn previous_action_is_the_clipped_command_and_history_the_past_frames() {
    let config = extended_config(ObsConfig { previous_action: true, history: 2, ..Default::default() });
    let mut env = Env::new(&config, 5);
    assert_eq!(env.obs_dim(), 7 + 4 + 14);
    let first = env.observation().to_vec();
    // At reset: no previous command; the history repeats the first frame.
    assert_eq!(&first[7..11], &[0.0; 4]);
    assert_eq!(&first[11..18], &first[..7]);
    assert_eq!(&first[18..25], &first[..7]);
    let mut frames = vec![first[..7].to_vec(), first[..7].to_vec()];
    for k in 0..50 {
        let action = [1.5, -0.2, 0.25 + 0.01 * k as f32, 0.7];
        let before = env.observation()[..7].to_vec();
        let step = env.step(action).expect("step");
        assert_eq!(&step.obs[7..11], &[1.0, 0.0, action[2], 0.7]);
        frames.insert(0, before);
        assert_eq!(&step.obs[11..18], &frames[0][..], "newest past frame at step {k}");
        assert_eq!(&step.obs[18..25], &frames[1][..], "older past frame at step {k}");
    }
}

#[test]
fn measured_rate_is_the_gyro_reading_between_the_integral_and_the_history() {
    let obs = ObsConfig { error_integral: true, measured_rate: true, history: 1, ..Default::default() };
    let mut config = extended_config(obs);
    // A noisy gyro, so that its reading and the true rate differ.
    config.sim.gyro = crate::noise::GyroNoise::adis16448();
    let mut env = Env::new(&config, 6);
    assert_eq!(env.obs_dim(), 7 + 3 + 3 + 7);
    // At reset the reading is the one the first rate error was taken from.
    let (first, target) = (env.observation().to_vec(), env.target_rad_s());
    for a in 0..3 {
        let gyro = target[a] - f64::from(first[a]);
        assert!((f64::from(first[10 + a]) - gyro).abs() < 1e-5 * (1.0 + target[a].abs()), "axis {a}");
    }
    let mut differs = false;
    for k in 0..300 {
        let before = env.observation()[..7].to_vec();
        let step = env.step(some_actions(1, k).try_into().expect("four actions")).expect("step");
        for a in 0..3 {
            assert_eq!(step.obs[10 + a], step.info.gyro_rad_s[a] as f32, "step {k} axis {a}");
            assert_eq!(step.obs[a], (step.info.target_rad_s[a] - step.info.gyro_rad_s[a]) as f32);
            differs |= step.info.gyro_rad_s[a] != step.info.omega_rad_s[a];
        }
        assert_eq!(&step.obs[13..20], &before[..], "the history follows the rate, step {k}");
    }
    assert!(differs, "the gyro never differed from the true rate");
}

/// `duty_residual` is what the actuator added to the command, read back
/// from the rotor speeds: with the OU noise on, the applied duty minus the
/// commanded one (both clipped); without it, zero. Free flight steps the
/// rotors by the same law, so the estimate holds there too.
#[test]
fn duty_residual_is_the_applied_minus_the_commanded_duty() {
    for (noise, mode) in [(true, SimMode::Rig), (false, SimMode::Rig), (true, SimMode::Free)] {
        let obs = ObsConfig { error_integral: true, duty_residual: true, history: 1, ..Default::default() };
        let mut config = extended_config(obs);
        config.actuator_noise.enabled = noise;
        config.sim.mode = mode;
        config.task.ep_episode_s = 0.25;
        let mut env = Env::new(&config, 11);
        assert_eq!(env.obs_dim(), 7 + 3 + 4 + 7);
        assert_eq!(&env.observation()[10..14], &[0.0; 4], "zero at reset");
        let (mut largest, mut resets) = (0.0f64, 0);
        for k in 0..600 {
            let action: [f32; 4] = some_actions(1, k).try_into().expect("four actions");
            let step = env.step(action).expect("step");
            for i in 0..4 {
                let want = step.info.applied_action[i] - f64::from(action[i].clamp(0.0, 1.0));
                let got = f64::from(step.obs[10 + i]);
                assert!((got - want).abs() < 1e-5, "{noise} {mode:?} step {k} motor {i}: {got} against {want}");
                largest = largest.max(want.abs());
            }
            if step.truncated {
                resets += 1;
                assert_eq!(&env.observation()[10..14], &[0.0; 4], "zero again after the reset");
            }
        }
        assert_eq!(resets, 2);
        if noise {
            assert!(largest > 0.1, "the noise never showed: {largest}");
        } else {
            assert!(largest < 1e-12, "no noise, yet {largest}");
        }
    }
}

#[test]
fn critic_tail_is_the_applied_actuator_noise_and_zero_without_it() {
    let obs = ObsConfig { history: 1, critic_actuator_noise: true, ..Default::default() };
    let mut config = extended_config(obs.clone());
    config.actuator_noise.enabled = true;
    let mut env = Env::new(&config, 3);
    assert_eq!(env.obs_dim(), 7 + 7 + 4);
    // At reset the noise state is mu.
    assert_eq!(&env.observation()[14..18], &[config.actuator_noise.mu as f32; 4]);
    let mut compared = 0;
    for k in 0..400 {
        let action = [0.5f32; 4];
        let before = env.observation()[..7].to_vec();
        let step = env.step(action).expect("step");
        assert_eq!(&step.obs[7..14], &before[..], "the history sits before the critic tail, step {k}");
        for i in 0..4 {
            let applied = step.info.applied_action[i];
            // Where the sum was not clipped, the applied duty is action + noise.
            if applied > 0.0 && applied < 1.0 {
                let noise = applied - f64::from(action[i]);
                assert!((f64::from(step.obs[14 + i]) - noise).abs() < 1e-6, "step {k} motor {i}");
                compared += 1;
            }
        }
    }
    assert!(compared > 200, "only {compared} unclipped samples");
    // The same layout without noise: the tail is zero.
    let mut quiet = Env::new(&extended_config(obs), 3);
    for k in 0..50 {
        let step = quiet.step(some_actions(1, k).try_into().expect("four actions")).expect("step");
        assert_eq!(&step.obs[14..18], &[0.0; 4]);
    }
}

#[test]
fn extended_observations_and_cont_suite_agree_between_batch_and_single_envs() {
    let mut config = extended_config(ObsConfig {
        error_integral: true,
        previous_action: true,
        measured_rate: true,
        duty_residual: true,
        history: 1,
        ..Default::default()
    });
    config.task.suite = Suite::Cont;
    config.task.cont_episode_s = 0.6;
    config.actuator_noise.enabled = true;
    let dim = config.obs.dim();
    let seeds: Vec<u64> = (20..27).collect();
    let mut batch = VecEnv::new(&config, &seeds);
    let mut singles: Vec<Env> = seeds.iter().map(|s| Env::new(&config, *s)).collect();
    let mut ended = 0;
    for k in 0..1300 {
        let actions = some_actions(seeds.len(), k);
        batch.step(&actions).expect("step");
        for (e, env) in singles.iter_mut().enumerate() {
            let step = env.step(actions[e * 4..e * 4 + 4].try_into().expect("four actions")).expect("step");
            assert_eq!(step.reward.to_bits(), batch.rewards()[e].to_bits());
            assert_eq!(env.observation(), &batch.obs()[e * dim..(e + 1) * dim]);
            if step.truncated {
                ended += 1;
                assert_eq!(&step.obs[..], &batch.final_obs()[e * dim..(e + 1) * dim]);
            }
        }
    }
    assert_eq!(ended, 2 * seeds.len());
}

/// Steps two environments of either reward kind side by side over 1200
/// steps (an episode end included), one plain and one with `charge` set on
/// its `[reward]`, checks that they differ only in the reward, by
/// `expected(rotor speeds before the step, after it, ω_max)` at every
/// step, and returns the largest charge seen and the steps on which every
/// rotor sped up, with their charges.
fn charged_side_by_side(
    charge: impl Fn(&mut crate::reward::RewardConfig),
    expected: impl Fn(&[f64; 4], &[f64; 4], f64) -> f64,
) -> (f64, Vec<f64>) {
    let (mut largest, mut rising) = (0.0f64, Vec::new());
    for kind in [RewardKind::Eeac, RewardKind::Gymfc] {
        let mut plain = Config::default();
        plain.reward.kind = kind;
        plain.actuator_noise.enabled = true;
        let mut charged = plain.clone();
        charge(&mut charged.reward);
        let (mut a, mut b) = (Env::new(&plain, 9), Env::new(&charged, 9));
        let omega_max = plain.sim.airframe.max_rotor_speed_rad_s;
        // Episodes start from rest (`task.initial_rotor_speed_fraction` 0).
        let mut before = [0.0; 4];
        for k in 0..1200 {
            let action: [f32; 4] = some_actions(1, k).try_into().expect("four actions");
            let (sa, sb) = (a.step(action).expect("step"), b.step(action).expect("step"));
            assert_eq!((&sa.obs, sa.info, sa.truncated), (&sb.obs, sb.info, sb.truncated), "step {k}");
            let after = sa.info.rotor_after_rad_s;
            let want = expected(&before, &after, omega_max);
            let got = f64::from(sa.reward) - f64::from(sb.reward);
            assert!((got - want).abs() < 1e-5, "{kind:?} step {k}: charged {got}, expected {want}");
            largest = largest.max(got);
            if (0..4).all(|i| after[i] >= before[i]) && after != before {
                rising.push(got);
            }
            before = if sa.truncated { [0.0; 4] } else { after };
        }
    }
    (largest, rising)
}

/// `reward.power_weight` charges each step `β·mean_i (ω_i/ω_max)³` of the
/// rotor speeds after it, on either reward kind, and changes nothing else.
#[test]
fn power_weight_charges_the_shaft_power_fraction_and_nothing_else() {
    let (largest, _) = charged_side_by_side(
        |r| r.power_weight = 0.7,
        |_, after, w_max| 0.7 * after.iter().map(|x| (x / w_max).powi(3)).sum::<f64>() / 4.0,
    );
    assert!(largest > 0.05, "the rotors never ran fast enough to show the charge: {largest}");
}

/// `reward.rotor_change_weight` charges each step `w·mean_i |ω'_i − ω_i| /
/// ω_max` of the rotor speeds before and after it, on either reward kind,
/// and changes nothing else.
#[test]
fn rotor_change_weight_charges_the_rotor_change_and_nothing_else() {
    let (largest, rising) = charged_side_by_side(
        |r| r.rotor_change_weight = 40.0,
        |before, after, w_max| 40.0 * (0..4).map(|i| (after[i] - before[i]).abs()).sum::<f64>() / 4.0 / w_max,
    );
    assert!(largest > 0.1, "the rotors never moved fast enough to show the charge: {largest}");
    assert!(rising.iter().any(|&c| c > 0.0), "a spin-up went free");
}

/// `reward.spin_down_weight` charges each step `d·mean_i max(0, ω_i − ω'_i)
/// / ω_max`: only rotors that slow down, on either reward kind, and
/// changes nothing else.
#[test]
fn spin_down_weight_charges_slowing_rotors_only() {
    let (largest, rising) = charged_side_by_side(
        |r| r.spin_down_weight = 40.0,
        |before, after, w_max| 40.0 * (0..4).map(|i| (before[i] - after[i]).max(0.0)).sum::<f64>() / 4.0 / w_max,
    );
    assert!(largest > 0.1, "the rotors never slowed fast enough to show the charge: {largest}");
    assert!(rising.len() >= 5, "too few steps with every rotor rising: {}", rising.len());
    assert!(rising.iter().all(|&c| c == 0.0), "rising rotors were charged: {rising:?}");
}

/// [`VecEnv::set_change_charges`] takes the rotor-change and spin-down
/// charges out of the reward, bit for bit as if their weights were 0, puts
/// them back as if they had never left, and changes nothing else (the
/// power charge stays).
#[test]
fn change_charges_can_be_left_out_and_put_back() {
    let mut plain = Config::default();
    plain.reward.power_weight = 0.3;
    plain.actuator_noise.enabled = true;
    let mut charged = plain.clone();
    charged.reward.rotor_change_weight = 40.0;
    charged.reward.spin_down_weight = 20.0;
    let seeds = [3, 4, 5];
    let (mut a, mut b, mut c) =
        (VecEnv::new(&plain, &seeds), VecEnv::new(&charged, &seeds), VecEnv::new(&charged, &seeds));
    c.set_change_charges(false);
    let n = seeds.len();
    let mut differed = 0;
    for k in 0..600 {
        if k == 300 {
            c.set_change_charges(true);
        }
        let actions = some_actions(n, k);
        for env in [&mut a, &mut b, &mut c] {
            env.step(&actions).expect("step");
        }
        assert_eq!(a.obs(), c.obs(), "step {k}");
        assert_eq!(b.obs(), c.obs(), "step {k}");
        if k < 300 {
            assert_eq!(a.rewards(), c.rewards(), "step {k}: charged while the charges were out");
        } else {
            assert_eq!(b.rewards(), c.rewards(), "step {k}: the charges came back changed");
        }
        differed += usize::from(a.rewards() != b.rewards());
    }
    assert!(differed > 300, "the charges changed only {differed} of 600 steps");
}

#[test]
fn actuator_noise_can_be_drawn_per_episode() {
    let mut config = Config::default();
    config.actuator_noise.episode_probability = 0.5;
    let seeds: Vec<u64> = (0..200).collect();
    let mut env = VecEnv::new(&config, &seeds);
    env.step(&vec![0.5; seeds.len() * ACT_DIM]).expect("step");
    let noisy = (0..seeds.len()).filter(|&e| env.info()[e].applied_action != [0.5; 4]).count();
    // Binomial(200, 1/2): within five standard deviations (7.1) of 100.
    assert!((65..=135).contains(&noisy), "{noisy} of 200 episodes noisy");
    // Probability 1 (the paper) draws nothing extra: the same numbers as before.
    let mut always = Config::default();
    always.actuator_noise.episode_probability = 1.0;
    let (mut a, mut b) = (VecEnv::new(&always, &[7]), VecEnv::new(&Config::default(), &[7]));
    for _ in 0..100 {
        a.step(&[0.4; 4]).expect("step");
        b.step(&[0.4; 4]).expect("step");
        assert_eq!(a.info()[0], b.info()[0]);
    }
    assert_ne!(a.info()[0].applied_action, [0.4; 4]);
}

#[test]
fn extensions_start_afresh_after_an_auto_reset() {
    let mut config =
        extended_config(ObsConfig { error_integral: true, previous_action: true, history: 1, ..Default::default() });
    config.task.ep_episode_s = 0.05;
    let mut env = VecEnv::new(&config, &[11]);
    let dim = env.obs_dim();
    for _ in 0..49 {
        env.step(&[0.9, 0.1, 0.8, 0.2]).expect("step");
    }
    env.step(&[0.9, 0.1, 0.8, 0.2]).expect("last step");
    assert!(env.truncated()[0]);
    // The ended episode's last observation keeps its memory ...
    let last = &env.final_obs()[..dim];
    assert!(last[7..10].iter().any(|v| *v != 0.0), "{last:?}");
    assert_eq!(&last[10..14], &[0.9, 0.1, 0.8, 0.2]);
    assert_ne!(&last[14..21], &last[..7]);
    // ... and the fresh one starts from none.
    let fresh = &env.obs()[..dim];
    assert_eq!(&fresh[7..14], &[0.0; 7]);
    assert_eq!(&fresh[14..21], &fresh[..7]);
}

/// A configuration with the residual PID on, around base duty `throttle`.
fn residual_config(throttle: f64) -> Config {
    let mut c = quiet_config();
    c.residual = crate::pid::ResidualConfig { enabled: true, throttle, ..Default::default() };
    c
}

#[test]
fn a_zero_residual_flies_exactly_the_pid_baseline() {
    // Reference loop: the PID baseline on an environment without the
    // residual, fed the observation and target of each step, against the
    // residual environment stepped with zero actions. Two episodes (the
    // PID is reset at the auto-reset between them), actuator noise on so
    // that the clipping of noisy duties is in the comparison too.
    for noise in [false, true] {
        let mut on = residual_config(0.3);
        on.actuator_noise.enabled = noise;
        let off = Config { residual: crate::pid::ResidualConfig::off(), ..on.clone() };
        let mut env = Env::new(&on, 17);
        let mut reference = Env::new(&off, 17);
        let mut pid = crate::pid::PidController::new(on.residual.pid().expect("on"), on.sim.dt_s);
        let mut obs = reference.observation().to_vec();
        for step in 0..2 * env.episode_steps() {
            let target = reference.target_rad_s();
            let error = std::array::from_fn(|a| f64::from(obs[a]));
            let measured = std::array::from_fn(|a| target[a] - error[a]);
            let duty = pid.update(error, measured).map(|d| d as f32);
            let want = reference.step(duty).expect("finite");
            let got = env.step([0.0; ACT_DIM]).expect("finite");
            assert_eq!(got, want, "noise {noise}, step {step}");
            obs = reference.observation().to_vec();
            if want.truncated || want.terminated {
                pid.reset();
            }
        }
    }
}

#[test]
fn the_residual_is_added_to_the_pid_duty_before_the_clip() {
    // One step from reset: the PID's first duty (no derivative yet) plus
    // the action, clipped, is the applied duty of every motor.
    let config = residual_config(0.25);
    let mut env = Env::new(&config, 3);
    let obs = env.observation().to_vec();
    let target = env.target_rad_s();
    let mut pid = crate::pid::PidController::new(config.residual.pid().expect("on"), config.sim.dt_s);
    let error = std::array::from_fn(|a| f64::from(obs[a]));
    let duty = pid.update(error, std::array::from_fn(|a| target[a] - error[a]));
    let action = [0.1, -0.4, 0.9, -0.05];
    let step = env.step(action).expect("finite");
    for i in 0..ACT_DIM {
        let want = f64::from((duty[i] as f32 + action[i]).clamp(0.0, 1.0));
        assert_eq!(step.info.applied_action[i], want, "motor {i}");
    }
    assert!(step.info.applied_action.iter().any(|&d| d == 0.0 || d == 1.0), "a clip was exercised");
}

#[test]
fn a_residual_batch_equals_single_residual_environments() {
    let config = residual_config(0.4);
    let seeds = [5, 6, 7, 8, 9];
    let mut batch = VecEnv::new(&config, &seeds);
    let mut singles: Vec<Env> = seeds.iter().map(|&s| Env::new(&config, s)).collect();
    for k in 0..1500 {
        let actions: Vec<f32> = some_actions(seeds.len(), k).iter().map(|a| a - 0.5).collect();
        batch.step(&actions).expect("finite");
        for (e, single) in singles.iter_mut().enumerate() {
            let step = single.step(actions[e * ACT_DIM..(e + 1) * ACT_DIM].try_into().expect("4")).expect("finite");
            let at = e * OBS_DIM;
            let got =
                if step.truncated { &batch.final_obs()[at..at + OBS_DIM] } else { &batch.obs()[at..at + OBS_DIM] };
            assert_eq!(got, &step.obs[..], "env {e}, step {k}");
        }
    }
}
