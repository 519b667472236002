//! The batch of one update, as CleanRL builds it: values and GAE per chunk,
//! flattened into `b_obs`, `b_actions`, ... in chunk order; a recurrent
//! policy's training segments (`ppo.bptt_steps` consecutive steps of one
//! environment, each with the state it starts from); and the minibatches
//! gathered from it, with the inputs of the CAPS regulariser.

use eeac_common::env::ACT_DIM;
use eeac_common::nn::{CapsBatch, CapsCoefs, Minibatch, Real, Sequences};
use eeac_common::rollout::TrajectoryChunk;
use eeac_common::seed;
use eeac_common::train::Recurrent;

use super::Learner;
use crate::gae::{self, GaeInput};

/// Rollout values are taken on two threads (with [`Learner::threads`] 2)
/// for chunks of at least twice this many samples.
const MIN_HALF_ROWS: usize = 128;

/// The flattened rollout batch.
#[derive(Debug, Default)]
pub(super) struct Batch {
    pub(super) b_obs: Vec<f32>,
    pub(super) b_actions: Vec<f32>,
    pub(super) b_logprobs: Vec<f32>,
    pub(super) b_advantages: Vec<f32>,
    pub(super) b_returns: Vec<f32>,
    pub(super) b_values: Vec<f32>,
    /// A recurrent policy's training segments; `None` for a feed-forward
    /// policy.
    pub(super) segments: Option<Segments>,
    /// The observation after each sample's step, for the CAPS temporal
    /// term (empty when it is off).
    pub(super) b_next_obs: Vec<f32>,
    /// 1 where `b_next_obs` is a state of the same episode, 0 where the
    /// episode ended at the sample's step (empty when the term is off).
    pub(super) b_next_valid: Vec<f32>,
    /// Gathered minibatch.
    pub(super) mb: MinibatchBuffers,
}

/// The training segments of a recurrent policy's batch: `steps`
/// consecutive steps of one environment each, in chunk order, then
/// segment-major, then environment order (the chunks' `initial_states`
/// order).
#[derive(Debug, Default)]
pub(super) struct Segments {
    /// Steps per segment (`ppo.bptt_steps`).
    pub(super) steps: usize,
    /// Values of the state.
    pub(super) state_dim: usize,
    /// The batch index of each segment's first sample.
    pub(super) first: Vec<usize>,
    /// The distance in the batch between two steps of a segment (its
    /// chunk's environment count).
    pub(super) stride: Vec<usize>,
    /// Each segment's initial state, `[segment][state_dim]`.
    pub(super) h0: Vec<f32>,
    /// Per sample: the state is zeroed before this step (an episode ended
    /// at the step before, inside the segment).
    pub(super) resets: Vec<bool>,
    /// Per sample: its segment.
    pub(super) segment_of: Vec<u32>,
}

impl Segments {
    /// The samples of the segments `mb_segs`, time-major (`[t][s]`), as
    /// the loss takes a minibatch of sequences.
    pub(super) fn samples(&self, mb_segs: &[usize], out: &mut Vec<usize>) {
        out.clear();
        for t in 0..self.steps {
            out.extend(mb_segs.iter().map(|&s| self.first[s] + t * self.stride[s]));
        }
    }
}

/// One gathered minibatch (`b_obs[mb_inds]`, ...), owned.
#[derive(Debug, Default)]
pub(super) struct MinibatchBuffers {
    obs: Vec<f32>,
    actions: Vec<f32>,
    logprobs: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    values: Vec<f32>,
    /// A recurrent policy's minibatch: the initial states of its
    /// sequences, `[s][state_dim]`, ...
    h0: Vec<f32>,
    /// ... and the resets of its samples.
    resets: Vec<bool>,
    /// Whether the minibatch is made of sequences.
    sequences: bool,
    /// CAPS: `b_next_obs[mb_inds]` (empty when the temporal term is off).
    next_obs: Vec<f32>,
    /// CAPS: `b_next_valid[mb_inds]`.
    next_valid: Vec<f32>,
    /// CAPS: the observations plus their perturbation (empty when the
    /// spatial term is off).
    noisy_obs: Vec<f32>,
}

impl MinibatchBuffers {
    /// Copies the samples `mb_inds` of `b` (observations `obs_dim` wide).
    pub(super) fn gather(&mut self, b: &Batch, obs_dim: usize, mb_inds: &[usize]) {
        for v in [
            &mut self.obs,
            &mut self.actions,
            &mut self.logprobs,
            &mut self.advantages,
            &mut self.returns,
            &mut self.values,
        ] {
            v.clear();
        }
        let d = obs_dim;
        for &i in mb_inds {
            self.obs.extend_from_slice(&b.b_obs[i * d..(i + 1) * d]);
            self.actions.extend_from_slice(&b.b_actions[i * ACT_DIM..(i + 1) * ACT_DIM]);
            self.logprobs.push(b.b_logprobs[i]);
            self.advantages.push(b.b_advantages[i]);
            self.returns.push(b.b_returns[i]);
            self.values.push(b.b_values[i]);
        }
        self.sequences = b.segments.is_some();
        self.h0.clear();
        self.resets.clear();
        if let Some(seg) = &b.segments {
            // Time-major: the first row of samples are the segments' first steps.
            let seqs = mb_inds.len() / seg.steps;
            for &i in &mb_inds[..seqs] {
                let s = seg.segment_of[i] as usize;
                self.h0.extend_from_slice(&seg.h0[s * seg.state_dim..(s + 1) * seg.state_dim]);
            }
            self.resets.extend(mb_inds.iter().map(|&i| seg.resets[i]));
        }
    }

    /// The CAPS inputs of the samples `mb_inds`, after [`Self::gather`]:
    /// their next observations (when `coefs` weighs the temporal term), and
    /// their observations perturbed by `N(0, spatial_std²)` drawn from `rng`
    /// in sample order (when it weighs the spatial term).
    pub(super) fn gather_caps(
        &mut self,
        b: &Batch,
        obs_dim: usize,
        mb_inds: &[usize],
        coefs: &CapsCoefs,
        spatial_std: f32,
        rng: &mut seed::Rng,
    ) {
        for v in [&mut self.next_obs, &mut self.next_valid, &mut self.noisy_obs] {
            v.clear();
        }
        let d = obs_dim;
        if coefs.temporal_weight > 0.0 {
            for &i in mb_inds {
                self.next_obs.extend_from_slice(&b.b_next_obs[i * d..(i + 1) * d]);
                self.next_valid.push(b.b_next_valid[i]);
            }
        }
        if coefs.spatial_weight > 0.0 {
            let std = spatial_std;
            self.noisy_obs.extend(self.obs.iter().map(|&x| x + std * f32::sample_standard_normal(rng)));
        }
    }

    /// The CAPS regulariser's view of the gathered minibatch.
    pub(super) fn caps_view(&self) -> CapsBatch<'_> {
        CapsBatch {
            b_obs: &self.obs,
            b_next_obs: &self.next_obs,
            b_next_valid: &self.next_valid,
            b_noisy_obs: &self.noisy_obs,
        }
    }

    /// The minibatch as the loss takes it.
    pub(super) fn view(&self) -> Minibatch<'_> {
        Minibatch {
            b_obs: &self.obs,
            b_actions: &self.actions,
            b_logprobs: &self.logprobs,
            b_advantages: &self.advantages,
            b_returns: &self.returns,
            b_values: &self.values,
            seq: self.sequences.then_some(Sequences { h0: &self.h0, resets: &self.resets }),
        }
    }
}

impl Learner {
    /// Values, GAE and the flat batch from `chunks`.
    pub(super) fn assemble(&mut self, chunks: &[TrajectoryChunk], gamma: f32, lambda: f32, reward_scale: f32) {
        let b = &mut self.batch;
        for v in
            [&mut b.b_obs, &mut b.b_actions, &mut b.b_logprobs, &mut b.b_advantages, &mut b.b_returns, &mut b.b_values]
        {
            v.clear();
        }
        b.b_next_obs.clear();
        b.b_next_valid.clear();
        let caps_temporal = self.config.ppo.caps_temporal_weight > 0.0;
        let two = self.threads >= 2;
        let ppo = &self.config.ppo;
        b.segments = (ppo.recurrent == Recurrent::Gru).then(|| Segments {
            steps: ppo.bptt_steps,
            state_dim: ppo.gru_hidden,
            ..Segments::default()
        });
        for c in chunks {
            if let Some(seg) = b.segments.as_mut() {
                // Checked by `check_chunk`: the chunk's states are the run's
                // width and its segments `num_steps / bptt_steps`.
                let offset = b.b_obs.len() / c.obs_dim;
                let (n, len) = (c.num_envs, seg.steps);
                for k in 0..c.num_steps / len {
                    for e in 0..n {
                        seg.first.push(offset + k * len * n + e);
                        seg.stride.push(n);
                    }
                }
                seg.h0.extend_from_slice(&c.initial_states);
                let base = seg.first.len() - c.segments() * n;
                for t in 0..c.num_steps {
                    for e in 0..n {
                        let before = t.checked_sub(1).map(|p| p * n + e);
                        let ended = before.is_some_and(|i| c.terminated[i] || c.truncated[i]);
                        seg.resets.push(t % len != 0 && ended);
                        seg.segment_of.push((base + (t / len) * n + e) as u32);
                    }
                }
            }
            let (n, t_max) = (c.num_envs, c.num_steps);
            let steps = c.steps();
            let mut values = vec![0.0f32; steps];
            if two && steps >= 2 * MIN_HALF_ROWS {
                // Each value depends on its own observation only (the
                // forward pass gives the same bits in any batch), so the
                // two halves can be taken apart.
                let value = &mut self.agent.value;
                let twin = self.value_twin.get_or_insert_with(|| value.clone());
                twin.params_mut().copy_from_slice(value.params());
                let half = steps / 2;
                let (obs_a, obs_b) = c.obs.split_at(half * c.obs_dim);
                let (values_a, values_b) = values.split_at_mut(half);
                std::thread::scope(|scope| {
                    scope.spawn(|| twin.forward(obs_b, values_b));
                    value.forward(obs_a, values_a);
                });
            } else {
                self.agent.value.forward(&c.obs, &mut values);
            }
            let mut next_values = vec![0.0f32; steps];
            let mut boot = vec![0.0f32; n];
            self.agent.value.forward(&c.next_obs, &mut boot);
            for t in 0..t_max {
                for e in 0..n {
                    next_values[t * n + e] = if t + 1 < t_max { values[(t + 1) * n + e] } else { boot[e] };
                }
            }
            if !c.final_obs.is_empty() {
                let fin: Vec<f32> = c.final_obs.iter().flat_map(|(_, o)| o.iter().copied()).collect();
                let mut fin_values = vec![0.0f32; c.final_obs.len()];
                self.agent.value.forward(&fin, &mut fin_values);
                for ((i, _), v) in c.final_obs.iter().zip(fin_values) {
                    next_values[*i as usize] = v;
                }
            }
            let rewards: Vec<f32> = c.rewards.iter().map(|r| r * reward_scale).collect();
            let (mut adv, mut ret) = (vec![0.0f32; steps], vec![0.0f32; steps]);
            let input = GaeInput {
                num_envs: n,
                num_steps: t_max,
                rewards: &rewards,
                values: &values,
                next_values: &next_values,
                terminated: &c.terminated,
                truncated: &c.truncated,
            };
            gae::compute(&input, gamma, lambda, &mut adv, &mut ret);
            b.b_obs.extend_from_slice(&c.obs);
            b.b_actions.extend_from_slice(&c.actions);
            b.b_logprobs.extend_from_slice(&c.logprobs);
            b.b_advantages.extend_from_slice(&adv);
            b.b_returns.extend_from_slice(&ret);
            b.b_values.extend_from_slice(&values);
            if caps_temporal {
                // The state after step (t, e) is row (t + 1, e), or the
                // chunk's next observation after its last step; a step that
                // ended its episode has none the policy acted in.
                let d = c.obs_dim;
                for t in 0..t_max {
                    for e in 0..n {
                        let i = t * n + e;
                        let next = if t + 1 < t_max {
                            &c.obs[(i + n) * d..(i + n + 1) * d]
                        } else {
                            &c.next_obs[e * d..(e + 1) * d]
                        };
                        b.b_next_obs.extend_from_slice(next);
                        b.b_next_valid.push(if c.terminated[i] || c.truncated[i] { 0.0 } else { 1.0 });
                    }
                }
            }
        }
    }
}
