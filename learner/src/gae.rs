//! Generalised advantage estimation (Schulman et al., "High-Dimensional
//! Continuous Control Using Generalized Advantage Estimation", 2016) over
//! one chunk, with time-limit truncation kept apart from termination.
//!
//! For step `t` of environment `e` the value of the state *after* the step is
//! * 0 if the step terminated the episode (nothing follows);
//! * `V(final_obs)` if it was truncated (the episode was cut, not over: the
//!   bootstrap of Pardo et al., "Time Limits in Reinforcement Learning",
//!   2018);
//! * `V(obs[t + 1])`, or `V(next_obs)` after the chunk's last step, otherwise.
//!
//! `δ_t = r_t + γ·V_next_t − V(obs_t)` and `A_t = δ_t + γλ·(1 − done_t)·A_{t+1}`
//! where `done_t` is either ending: advantages never flow across an episode
//! boundary. Returns are `A + V` (CleanRL's `returns = advantages + values`).

/// One chunk's inputs to GAE, time-major (`t * num_envs + e`).
#[derive(Clone, Copy, Debug)]
pub struct GaeInput<'a> {
    /// Environments per step.
    pub num_envs: usize,
    /// Steps per environment.
    pub num_steps: usize,
    /// Rewards.
    pub rewards: &'a [f32],
    /// `V(obs_t)`.
    pub values: &'a [f32],
    /// Value of the state after each step, per the rules above (entries of
    /// terminated steps are ignored).
    pub next_values: &'a [f32],
    /// Termination flags.
    pub terminated: &'a [bool],
    /// Truncation flags.
    pub truncated: &'a [bool],
}

/// Writes advantages and returns for `input` with discount `gamma` and GAE
/// parameter `gae_lambda`.
pub fn compute(input: &GaeInput, gamma: f32, gae_lambda: f32, advantages: &mut [f32], returns: &mut [f32]) {
    let GaeInput { num_envs, num_steps, rewards, values, next_values, terminated, truncated } = *input;
    for e in 0..num_envs {
        let mut lastgaelam = 0.0f32;
        for t in (0..num_steps).rev() {
            let i = t * num_envs + e;
            let next_value = if terminated[i] { 0.0 } else { next_values[i] };
            let delta = rewards[i] + gamma * next_value - values[i];
            let nextnonterminal = if terminated[i] || truncated[i] { 0.0 } else { 1.0 };
            lastgaelam = delta + gamma * gae_lambda * nextnonterminal * lastgaelam;
            advantages[i] = lastgaelam;
            returns[i] = lastgaelam + values[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The textbook sum `A_t = Σ_l (γλ)^l δ_{t+l}` over the rest of the
    /// episode inside the chunk, written as directly as possible.
    fn naive(input: &GaeInput, gamma: f64, lambda: f64) -> Vec<f64> {
        let (n, t_max) = (input.num_envs, input.num_steps);
        let delta = |i: usize| -> f64 {
            let next = if input.terminated[i] { 0.0 } else { f64::from(input.next_values[i]) };
            f64::from(input.rewards[i]) + gamma * next - f64::from(input.values[i])
        };
        let mut out = vec![0.0; n * t_max];
        for e in 0..n {
            for t in 0..t_max {
                let mut sum = 0.0;
                for (l, u) in (t..t_max).enumerate() {
                    let i = u * n + e;
                    sum += (gamma * lambda).powi(l as i32) * delta(i);
                    if input.terminated[i] || input.truncated[i] {
                        break;
                    }
                }
                out[t * n + e] = sum;
            }
        }
        out
    }

    fn pseudo(i: usize, scale: f32) -> f32 {
        ((i * 2654435761) % 1000) as f32 / 1000.0 * scale - scale / 2.0
    }

    #[test]
    fn matches_the_naive_sum_with_terminations_and_truncations() {
        let (n, t) = (3, 40);
        let rewards: Vec<f32> = (0..n * t).map(|i| pseudo(i, 2.0)).collect();
        let values: Vec<f32> = (0..n * t).map(|i| pseudo(i + 7, 5.0)).collect();
        let next_values: Vec<f32> = (0..n * t).map(|i| pseudo(i + 13, 5.0)).collect();
        let terminated: Vec<bool> = (0..n * t).map(|i| i % 29 == 5).collect();
        let truncated: Vec<bool> = (0..n * t).map(|i| i % 17 == 3 && i % 29 != 5).collect();
        let input = GaeInput {
            num_envs: n,
            num_steps: t,
            rewards: &rewards,
            values: &values,
            next_values: &next_values,
            terminated: &terminated,
            truncated: &truncated,
        };
        let (mut adv, mut ret) = (vec![0.0; n * t], vec![0.0; n * t]);
        compute(&input, 0.99, 0.95, &mut adv, &mut ret);
        let want = naive(&input, 0.99, 0.95);
        for i in 0..n * t {
            assert!((f64::from(adv[i]) - want[i]).abs() < 1e-4, "{i}: {} vs {}", adv[i], want[i]);
            assert!((ret[i] - (adv[i] + values[i])).abs() < 1e-6);
        }
    }

    #[test]
    fn truncation_bootstraps_and_termination_does_not() {
        // One env, two steps, reward 1, V = 0 everywhere but the state after
        // the last step, worth 10.
        let run = |terminated: bool, truncated: bool| {
            let input = GaeInput {
                num_envs: 1,
                num_steps: 2,
                rewards: &[1.0, 1.0],
                values: &[0.0, 0.0],
                next_values: &[0.0, 10.0],
                terminated: &[false, terminated],
                truncated: &[false, truncated],
            };
            let (mut adv, mut ret) = ([0.0; 2], [0.0; 2]);
            compute(&input, 0.5, 1.0, &mut adv, &mut ret);
            adv
        };
        // Continuing or truncated: A_1 = 1 + 0.5·10 = 6, A_0 = 1 + 0.5·6 = 4.
        assert_eq!(run(false, false), [4.0, 6.0]);
        assert_eq!(run(false, true), [4.0, 6.0]);
        // Terminated: nothing after the last step, A_1 = 1, A_0 = 1.5.
        assert_eq!(run(true, false), [1.5, 1.0]);
    }

    #[test]
    fn advantages_do_not_cross_episode_boundaries() {
        // Step 0 truncates; a huge reward at step 1 must not leak into A_0.
        let input = GaeInput {
            num_envs: 1,
            num_steps: 2,
            rewards: &[0.0, 100.0],
            values: &[0.0, 0.0],
            next_values: &[2.0, 0.0],
            terminated: &[false, false],
            truncated: &[true, false],
        };
        let (mut adv, mut ret) = ([0.0; 2], [0.0; 2]);
        compute(&input, 0.9, 0.9, &mut adv, &mut ret);
        assert!((adv[0] - 1.8).abs() < 1e-6, "{adv:?}");
    }
}
