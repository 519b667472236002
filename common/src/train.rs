//! Configuration of training: the PPO hyperparameters (`[ppo]`) and the run
//! (`[run]`: seed, length, checkpoints, actors).
//!
//! Defaults are the paper's Table I where it speaks (horizon 500, Adam step
//! 1e-4 annealed linearly to 0, 5 epochs, minibatch 32, γ 0.99, λ 0.95, 10 M
//! steps, a checkpoint every 100 k) and OpenAI baselines' PPO defaults where
//! it does not (clip 0.2, entropy 0 as ppo1 for GymFC, value coefficient
//! 0.5, gradient-norm clip 0.5). Names follow CleanRL's
//! `ppo_continuous_action.py` so the two read side by side.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::nn::Head;
use crate::validate::{Validate, check_non_negative, check_positive, check_range, join};

/// Over which samples advantages are normalised (`ppo.adv_norm_scope`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdvNormScope {
    /// Each minibatch by its own mean and std (CleanRL).
    #[default]
    Minibatch,
    /// The whole batch, once per update, before the epochs (baselines `ppo1`).
    Batch,
}

pub use crate::nn::MAX_GRU_HIDDEN;

/// The policy's network (`ppo.recurrent`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Recurrent {
    /// Feed-forward: the paper's MLP, `obs_dim` → 32 → 32 → 4.
    #[default]
    None,
    /// A GRU of `ppo.gru_hidden` units as the policy's input layer, in
    /// place of its first tanh layer: `obs_dim` → GRU → 32 → 4. The value
    /// net stays the feed-forward MLP: it is trained on the same
    /// observations and only ever evaluated in the learner.
    Gru,
}

/// The `[ppo]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Output head of the policy: `sigmoid` (the paper: mean in (0, 1)) or
    /// `linear` (GymFC's default PPO: the env clips to [0, 1]).
    pub head: Head,
    /// Initial `log_std` of every motor. The default, ln 0.1, gives a
    /// standard deviation of 10 % of the duty range: baselines' std of 1
    /// would be as wide as the whole range and drown the signal.
    pub log_std_init: f64,
    /// Normalise observations with a running mean and variance (kept in the
    /// checkpoint, applied by actors).
    pub obs_norm: bool,
    /// Steps per environment per rollout (Table I horizon T).
    pub num_steps: usize,
    /// Adam step size at the start (Table I: 1e-4).
    pub learning_rate: f64,
    /// Anneal the step size linearly to 0 over the run (Table I: ρ 1 → 0).
    pub anneal_lr: bool,
    /// Passes over each rollout batch (Table I: 5).
    pub update_epochs: usize,
    /// Samples per gradient step (Table I: 32).
    pub minibatch_size: usize,
    /// Discount γ (Table I: 0.99).
    pub gamma: f64,
    /// GAE λ (Table I: 0.95).
    pub gae_lambda: f64,
    /// Surrogate clip ε (baselines: 0.2).
    pub clip_coef: f64,
    /// Entropy bonus coefficient (baselines ppo1 for GymFC: 0).
    pub ent_coef: f64,
    /// Value-loss coefficient (baselines: 0.5).
    pub vf_coef: f64,
    /// Global gradient-norm clip (baselines: 0.5).
    pub max_grad_norm: f64,
    /// Normalise advantages (to mean 0 and unit sample std).
    pub norm_adv: bool,
    /// Over what `norm_adv` normalises: each minibatch (CleanRL, baselines
    /// `ppo2`) or the whole batch once per update (baselines `ppo1`, the
    /// implementation GymFC and the paper forked). With the paper's
    /// 32-sample minibatches the two differ: a minibatch's own mean and std
    /// are noisy estimates, and they rescale every minibatch's step.
    pub adv_norm_scope: AdvNormScope,
    /// Clip the value loss around the old values (baselines ppo2).
    pub clip_vloss: bool,
    /// Stop an update's epochs early when the approximate KL exceeds this.
    pub target_kl: Option<f64>,
    /// Mean duty of the freshly initialised policy: the output layer's bias
    /// is set so that the head gives this for a zero MLP output (its
    /// weights start at gain 0.01, so every observation gives nearly this).
    /// Absent (the default): a zero bias, as CleanRL, which is duty 0.5 with
    /// the sigmoid head and 0 with the linear one.
    ///
    /// In rig mode the common speed of the four rotors produces no torque,
    /// so the reward barely constrains it; a policy tends to stay near the
    /// base speed it starts from, and shaft power grows with its cube. This
    /// key is how a run chooses that starting point.
    pub initial_mean_duty: Option<f64>,
    /// Floor of every `log_std`: after each optimiser step the learned log
    /// standard deviations are raised to at least this (a projected
    /// gradient step). Absent (the default): no floor.
    ///
    /// The `eeac` reward charges the rotor changes that exploration itself
    /// causes, so PPO shrinks the policy's standard deviation as it learns
    /// (from 0.5 to 0.15 within 3 M steps at α = 10); at 1 kHz the motors'
    /// lag filters most of a white exploration noise away, and the little
    /// left drowns in the OU actuator noise. A floor keeps exploring.
    pub log_std_min: Option<f64>,
    /// When set, the exploration's `log_std` is a schedule instead of a
    /// learned parameter: after each update it is set to
    /// `log_std_init + (log_std_final − log_std_init)·s/S`, with `s` the
    /// environment steps trained so far and `S` = `run.total_steps`
    /// (linear in the log, so the std falls by the same factor in every
    /// equal stretch of training), so each rollout and the update on it
    /// share one std; the policy loss's gradient on it is dropped, and so
    /// is an entropy bonus (`ent_coef` must be 0). Absent (the default):
    /// `log_std` is learned from `log_std_init`, as in CleanRL. Like the
    /// learning rate's annealing, the schedule follows `S`: a run resumed
    /// with more `--steps` continues from the point of the longer schedule.
    ///
    /// Why: the `gymfc` reward is the L1 norm of the rate error, and a
    /// white exploration noise of std σ puts a floor under every hold's
    /// error in training; below it the expected reward barely depends on
    /// the mean command, so a learned σ that stays large (0.5 → 0.2 over
    /// best's first 10 M steps) leaves the holds' last hundredths of a
    /// rad/s untaught (experiments/README.md §4.9).
    pub log_std_final: Option<f64>,
    /// Rewards are multiplied by this before learning.
    ///
    /// Default 0.1, not the paper's implicit 1: with the `eeac` reward an
    /// untrained policy collects about −1.4 per step, so discounted returns
    /// reach −140, and a value net moved by Adam at 1e-4 per step needs
    /// millions of steps to get there (measured: explained variance stayed at
    /// 0 for the first 3 M steps at scale 1, and passed 0.98 within 1 M at
    /// 0.1). Both scales reach a similar policy by 10 M steps; 0.1 gets there
    /// 3 M steps sooner. See docs/reference/ppo.md §7 for the numbers.
    pub reward_scale: f64,
    /// Weight `λ_T` of the CAPS temporal smoothness term, the mean distance
    /// between the policy's mean actions at consecutive steps of an episode
    /// (`nn::CapsLoss`); 0 (the default) turns it off.
    pub caps_temporal_weight: f64,
    /// Weight `λ_S` of the CAPS spatial smoothness term, the mean distance
    /// between the mean actions of a state and of a perturbed copy of it;
    /// 0 (the default) turns it off.
    pub caps_spatial_weight: f64,
    /// Standard deviation `σ` of the spatial term's perturbation, in the
    /// units of the policy's input: standard deviations of each observation
    /// value when `obs_norm` is on.
    pub caps_spatial_std: f64,
    /// The policy's network: `"none"` (the default), the paper's MLP, or
    /// `"gru"`, a recurrent policy whose first layer is a GRU of
    /// `gru_hidden` units (a documented deviation of the network from the
    /// paper's). A recurrent policy keeps a state per environment, reset
    /// at every episode end; PPO trains it with truncated backpropagation
    /// through time over segments of `bptt_steps` steps of each
    /// environment, each started from the state the actor stored for it.
    /// Training, resuming, `eeac eval`, `report`, `sweep`, the live
    /// evaluator and `eeac export` (the state as an input and an output)
    /// run it.
    #[serde(skip_serializing_if = "is_feed_forward")]
    pub recurrent: Recurrent,
    /// Units of the GRU (`recurrent = "gru"`; 1 to [`MAX_GRU_HIDDEN`]). Default 32, the
    /// width of the layer it replaces.
    pub gru_hidden: usize,
    /// Steps of each training sequence of a recurrent policy (the
    /// truncation length of backpropagation through time). It must divide
    /// `num_steps` (each environment's rollout is cut into whole segments)
    /// and `minibatch_size` (a minibatch is `minibatch_size / bptt_steps`
    /// whole segments). Default 25.
    pub bptt_steps: usize,
    /// Correlation ρ in time of the exploration noise, in [0, 1): each
    /// environment's standard-normal draw of each motor follows
    /// `n_t = ρ·n_(t−1) + sqrt(1 − ρ²)·ξ_t`, started afresh (`n = ξ`) at every
    /// episode start, and the action is `mean + σ·n_t`. Every `n_t` is
    /// N(0, 1), so the log-probability PPO uses stays the Gaussian's of one
    /// step; what changes is how far the action moves from one step to the
    /// next (by `σ·sqrt(2(1 − ρ))` on average, against `σ·√2` for white
    /// noise). 0, the default, is white noise, the draws of every earlier
    /// run. The one-step log-probability is biased under a correlated
    /// noise (given the last draw the action is N(mean + σρn, σ²(1 − ρ²)));
    /// on `best`'s configuration it did not learn (experiments/README.md
    /// §4.5).
    pub exploration_correlation: f64,
}

/// Whether `recurrent` is the default feed-forward network, whose
/// configurations are written without the key (as before it existed).
fn is_feed_forward(recurrent: &Recurrent) -> bool {
    *recurrent == Recurrent::None
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            head: Head::Sigmoid,
            log_std_init: 0.1f64.ln(),
            obs_norm: true,
            num_steps: 500,
            learning_rate: 1e-4,
            anneal_lr: true,
            update_epochs: 5,
            minibatch_size: 32,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_coef: 0.2,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            norm_adv: true,
            adv_norm_scope: AdvNormScope::Minibatch,
            clip_vloss: true,
            target_kl: None,
            initial_mean_duty: None,
            log_std_min: None,
            log_std_final: None,
            reward_scale: 0.1,
            caps_temporal_weight: 0.0,
            caps_spatial_weight: 0.0,
            caps_spatial_std: 0.1,
            recurrent: Recurrent::None,
            gru_hidden: 32,
            bptt_steps: 25,
            exploration_correlation: 0.0,
        }
    }
}

impl PpoConfig {
    /// The scheduled `log_std` of the update after `trained` of `total`
    /// environment steps (`ppo.log_std_final`), or `None` when it is learned.
    pub fn scheduled_log_std(&self, trained: u64, total: u64) -> Option<f64> {
        let last = self.log_std_final?;
        let frac = if total == 0 { 1.0 } else { (trained as f64 / total as f64).min(1.0) };
        Some(self.log_std_init + (last - self.log_std_init) * frac)
    }
}

impl Validate for PpoConfig {
    fn validate(&self, key: &str) -> Result<()> {
        check_range(&join(key, "log_std_init"), self.log_std_init, -10.0, 2.0)?;
        check_count(&join(key, "num_steps"), self.num_steps, 1_000_000)?;
        check_positive(&join(key, "learning_rate"), self.learning_rate)?;
        check_count(&join(key, "update_epochs"), self.update_epochs, 1_000)?;
        check_count(&join(key, "minibatch_size"), self.minibatch_size, 1_000_000)?;
        check_range(&join(key, "gamma"), self.gamma, 0.0, 1.0)?;
        check_range(&join(key, "gae_lambda"), self.gae_lambda, 0.0, 1.0)?;
        check_positive(&join(key, "clip_coef"), self.clip_coef)?;
        check_non_negative(&join(key, "ent_coef"), self.ent_coef)?;
        check_non_negative(&join(key, "vf_coef"), self.vf_coef)?;
        check_positive(&join(key, "max_grad_norm"), self.max_grad_norm)?;
        check_non_negative(&join(key, "caps_temporal_weight"), self.caps_temporal_weight)?;
        check_non_negative(&join(key, "caps_spatial_weight"), self.caps_spatial_weight)?;
        check_positive(&join(key, "caps_spatial_std"), self.caps_spatial_std)?;
        if let Some(kl) = self.target_kl {
            check_positive(&join(key, "target_kl"), kl)?;
        }
        if let Some(last) = self.log_std_final {
            check_range(&join(key, "log_std_final"), last, -10.0, 2.0)?;
            if self.log_std_min.is_some() {
                return Err(Error::ConfigInvalid {
                    key: join(key, "log_std_min"),
                    reason: "a floor under a learned log_std; with ppo.log_std_final set it is not learned".into(),
                });
            }
            if self.ent_coef > 0.0 {
                return Err(Error::ConfigInvalid {
                    key: join(key, "ent_coef"),
                    reason: "the entropy bonus acts on log_std alone; with ppo.log_std_final set it is not learned"
                        .into(),
                });
            }
        }
        if let Some(floor) = self.log_std_min {
            let k = join(key, "log_std_min");
            check_range(&k, floor, -10.0, 2.0)?;
            if floor > self.log_std_init {
                return Err(Error::ConfigInvalid {
                    key: k,
                    reason: format!("{floor} is above ppo.log_std_init = {}", self.log_std_init),
                });
            }
        }
        if let Some(duty) = self.initial_mean_duty {
            let k = join(key, "initial_mean_duty");
            check_range(&k, duty, 0.0, 1.0)?;
            // The sigmoid head's pre-activation is clamped at ±15, where its
            // slope is 0: a start beyond it could never learn.
            let logit = (duty / (1.0 - duty)).ln();
            if self.head == Head::Sigmoid && logit.abs() >= crate::nn::SIGMOID_PREACT_LIMIT {
                return Err(Error::ConfigInvalid {
                    key: k,
                    reason: format!(
                        "the sigmoid head learns only for duties inside (sigmoid(-15), sigmoid(15)), got {duty}"
                    ),
                });
            }
        }
        check_positive(&join(key, "reward_scale"), self.reward_scale)?;
        check_count(&join(key, "gru_hidden"), self.gru_hidden, MAX_GRU_HIDDEN)?;
        check_count(&join(key, "bptt_steps"), self.bptt_steps, 1_000_000)?;
        let k = join(key, "exploration_correlation");
        check_range(&k, self.exploration_correlation, 0.0, 1.0)?;
        if self.exploration_correlation >= 1.0 {
            return Err(Error::ConfigInvalid {
                key: k,
                reason: "1: a noise correlated with itself forever never explores; it must be below 1".to_owned(),
            });
        }
        if self.recurrent == Recurrent::Gru {
            // The CAPS terms evaluate the policy on single states; a
            // recurrent policy's action depends on its state as well.
            for (other, weight) in
                [("caps_temporal_weight", self.caps_temporal_weight), ("caps_spatial_weight", self.caps_spatial_weight)]
            {
                if weight != 0.0 {
                    return Err(Error::ConfigInvalid {
                        key: join(key, other),
                        reason: format!(
                            "{weight}: the CAPS terms are not available for a recurrent policy (ppo.recurrent = \"gru\")"
                        ),
                    });
                }
            }
            for (other, value) in [("num_steps", self.num_steps), ("minibatch_size", self.minibatch_size)] {
                if value % self.bptt_steps != 0 {
                    return Err(Error::ConfigInvalid {
                        key: join(key, "bptt_steps"),
                        reason: format!(
                            "a recurrent policy trains on whole segments of {} steps, which must divide \
                             ppo.{other} = {value}",
                            self.bptt_steps
                        ),
                    });
                }
            }
        }
        Ok(())
    }
}

/// How the learner treats actors' chunks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SyncMode {
    /// Publish version v, wait for every actor's chunk of v, merge in actor
    /// id order, update: bit-for-bit reproducible.
    #[default]
    Sync,
    /// Actors never wait; chunks older than `max_policy_lag` are dropped.
    Async,
}

/// The `[run]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// The run seed; every stream derives from it (see [`crate::seed`]).
    pub seed: u64,
    /// Environment steps to train for (Table I: 10 M).
    pub total_steps: u64,
    /// Write a checkpoint every this many environment steps (paper: 100 k).
    pub checkpoint_every_steps: u64,
    /// Actor count (threads for `inproc`, processes otherwise).
    pub actors: usize,
    /// Environments stepped by each actor.
    pub envs_per_actor: usize,
    /// Sync or async collection.
    pub mode: SyncMode,
    /// Async mode: drop chunks more than this many versions old.
    pub max_policy_lag: u32,
    /// Sync mode: an actor whose chunk is this late is dropped from the
    /// update, s.
    pub straggler_deadline_s: f64,
    /// Elastic start: when fewer than `actors` have joined, the learner
    /// waits this long (s, from the moment it listens), then trains with
    /// those present, if there are at least `min_actors`. Late actors join
    /// at the next update. A sync run is bit-reproducible only if it kept
    /// its full actor count throughout.
    pub start_deadline_s: f64,
    /// Fewest actors an elastic start trains with (1 ≤ it ≤ `actors`).
    pub min_actors: usize,
    /// The learner stops with an error once a file of the run (the
    /// checkpoints, `progress.csv`, the TensorBoard event file) has failed
    /// this many write attempts in a row. A failed checkpoint leaves the
    /// previous ones intact and is tried again at the next checkpoint; a
    /// failed append is held in memory and tried again at the next
    /// checkpoint boundary, so each file gets one attempt per checkpoint
    /// interval.
    pub max_write_failures: u32,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 1,
            total_steps: 10_000_000,
            checkpoint_every_steps: 100_000,
            actors: 2,
            envs_per_actor: 10,
            mode: SyncMode::Sync,
            max_policy_lag: 1,
            straggler_deadline_s: 30.0,
            start_deadline_s: 60.0,
            min_actors: 1,
            max_write_failures: 3,
        }
    }
}

impl Validate for RunConfig {
    fn validate(&self, key: &str) -> Result<()> {
        if self.total_steps == 0 {
            return Err(invalid(&join(key, "total_steps"), "must be > 0"));
        }
        if self.checkpoint_every_steps == 0 {
            return Err(invalid(&join(key, "checkpoint_every_steps"), "must be > 0"));
        }
        check_count(&join(key, "actors"), self.actors, 4096)?;
        check_count(&join(key, "envs_per_actor"), self.envs_per_actor, 1 << 20)?;
        check_positive(&join(key, "straggler_deadline_s"), self.straggler_deadline_s)?;
        check_positive(&join(key, "start_deadline_s"), self.start_deadline_s)?;
        check_count(&join(key, "max_write_failures"), self.max_write_failures as usize, 1_000_000)?;
        if self.min_actors == 0 || self.min_actors > self.actors {
            return Err(invalid(
                &join(key, "min_actors"),
                &format!("must be between 1 and run.actors ({}), got {}", self.actors, self.min_actors),
            ));
        }
        Ok(())
    }
}

impl RunConfig {
    /// Environments across all actors.
    pub fn total_envs(&self) -> usize {
        self.actors * self.envs_per_actor
    }
}

fn invalid(key: &str, reason: &str) -> Error {
    Error::ConfigInvalid { key: key.to_owned(), reason: reason.to_owned() }
}

fn check_count(key: &str, value: usize, max: usize) -> Result<()> {
    if value == 0 || value > max {
        return Err(invalid(key, &format!("must lie in [1, {max}], got {value}")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scheduled_log_std_is_linear_in_the_trained_fraction_and_stops_at_its_end() {
        let mut ppo = PpoConfig { log_std_init: -0.5, ..PpoConfig::default() };
        assert_eq!(ppo.scheduled_log_std(10, 100), None, "learned by default");
        ppo.log_std_final = Some(-3.0);
        assert_eq!(ppo.scheduled_log_std(0, 100), Some(-0.5));
        assert_eq!(ppo.scheduled_log_std(40, 100), Some(-0.5 + (-2.5) * 0.4));
        assert_eq!(ppo.scheduled_log_std(100, 100), Some(-3.0));
        assert_eq!(ppo.scheduled_log_std(250, 100), Some(-3.0), "a resumed run past its budget stays at the end");
        assert_eq!(ppo.scheduled_log_std(0, 0), Some(-3.0));
        assert!(ppo.validate("ppo").is_ok());
        let floored = PpoConfig { log_std_min: Some(-4.0), ..ppo.clone() };
        let err = floored.validate("ppo").expect_err("a floor under a schedule");
        assert!(err.to_string().contains("ppo.log_std_min"), "{err}");
        let bonus = PpoConfig { ent_coef: 0.01, ..ppo.clone() };
        assert!(bonus.validate("ppo").expect_err("an entropy bonus").to_string().contains("ppo.ent_coef"));
        let wild = PpoConfig { log_std_final: Some(f64::NAN), ..ppo };
        assert!(wild.validate("ppo").expect_err("NaN").to_string().contains("ppo.log_std_final"));
    }
}
