//! The attitude-rate task: episodes, target suites and termination.
//!
//! * `ep` (GymFC's `_Ep` environments): one target per axis drawn from
//!   `U(−limit, limit)` at reset and held for the whole episode (1 s).
//! * `step` (the paper's Fig. 9): a 5 s episode whose targets are redrawn at
//!   t = 0.75 s and t = 3.75 s, so a controller's step responses can be read.
//!   The first target is drawn at reset like the others.
//! * `hold` (evaluation of long holds): an 8 s episode whose targets change
//!   at `hold_change_times_s` (1.3 s, 4.1 s, 6.2 s by default: holds of 1.3
//!   to 2.8 s, at times neither `step` nor a training suite uses).
//! * `cont` (a training suite of continuous targets): a `cont_episode_s`
//!   episode (5 s) whose target is redrawn after holds of random length,
//!   uniform in `cont_hold_s` (0.1 to 1 s), so a policy meets every phase of
//!   a transient and long stretches after it. An episode starts from rest
//!   with probability `cont_rest_probability`, otherwise from random rotor
//!   speeds (each uniform in [0, ω_max]) and body rates (each uniform in
//!   ±`cont_initial_rate_limit_rad_s`), so it also learns to recover from
//!   states a rest start never reaches.
//!
//! `ep`, `step` and `hold` episodes start from rest: body rates zero and the
//! rotors stopped (as GymFC's reset does), or at
//! `initial_rotor_speed_fraction · ω_max`.
//! Episodes end by truncation at their length. Termination is available
//! (`terminate_above_rate_rad_s`) but off by default: every reward here is a
//! penalty, so an early end would be a reward, and a policy could learn to
//! spin up on purpose.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::seed::Rng;
use crate::validate::{Validate, check_non_negative, check_positive, check_range, join};

/// Target suites.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Suite {
    /// One random target per episode (training and the paper's metrics).
    #[default]
    Ep,
    /// Targets that change at set times (step responses, Fig. 9).
    Step,
    /// Long holds: 8 s with targets changing at times no other suite uses.
    Hold,
    /// Continuous targets changing at random times, random starts
    /// (training).
    Cont,
}

impl Suite {
    /// Every suite.
    pub const ALL: [Suite; 4] = [Suite::Ep, Suite::Step, Suite::Hold, Suite::Cont];

    /// The suite's name in configuration files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Suite::Ep => "ep",
            Suite::Step => "step",
            Suite::Hold => "hold",
            Suite::Cont => "cont",
        }
    }
}

impl std::str::FromStr for Suite {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Suite::ALL
            .into_iter()
            .find(|suite| suite.name() == s)
            .ok_or_else(|| format!("unknown suite `{s}` (known: ep, step, hold, cont)"))
    }
}

/// The `[task]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    /// Which suite the environment draws targets from.
    pub suite: Suite,
    /// Targets are drawn from `U(−limit, limit)` per axis (roll, pitch, yaw),
    /// rad/s (docs/reference/simulator.md §3: 2π rad/s on every axis).
    pub target_limit_rad_s: [f64; 3],
    /// Length of an `ep` episode, s.
    pub ep_episode_s: f64,
    /// Length of a `step` episode, s.
    pub step_episode_s: f64,
    /// Times at which the `step` suite draws new targets, s, increasing.
    pub step_change_times_s: Vec<f64>,
    /// Length of a `hold` episode, s.
    pub hold_episode_s: f64,
    /// Times at which the `hold` suite draws new targets, s, increasing.
    pub hold_change_times_s: Vec<f64>,
    /// Length of a `cont` episode, s.
    pub cont_episode_s: f64,
    /// Shortest and longest hold of a `cont` target, s: each hold is drawn
    /// uniformly in between.
    pub cont_hold_s: [f64; 2],
    /// Probability that a `cont` episode starts from rest (otherwise from
    /// random rotor speeds and rates).
    pub cont_rest_probability: f64,
    /// Bound of the random initial body rates of a `cont` episode, rad/s.
    pub cont_initial_rate_limit_rad_s: f64,
    /// Rotor speed at reset as a fraction of ω_max (0: stopped, as GymFC).
    pub initial_rotor_speed_fraction: f64,
    /// Terminate an episode when any body rate exceeds this, rad/s. Absent
    /// (the default): never terminate.
    pub terminate_above_rate_rad_s: Option<f64>,
}

impl Default for TaskConfig {
    fn default() -> Self {
        TaskConfig {
            suite: Suite::Ep,
            target_limit_rad_s: [std::f64::consts::TAU; 3],
            ep_episode_s: 1.0,
            step_episode_s: 5.0,
            step_change_times_s: vec![0.75, 3.75],
            hold_episode_s: 8.0,
            hold_change_times_s: vec![1.3, 4.1, 6.2],
            cont_episode_s: 5.0,
            cont_hold_s: [0.1, 1.0],
            cont_rest_probability: 0.5,
            cont_initial_rate_limit_rad_s: 3.0,
            initial_rotor_speed_fraction: 0.0,
            terminate_above_rate_rad_s: None,
        }
    }
}

impl TaskConfig {
    /// Length of one episode of the configured suite, s.
    pub fn episode_s(&self) -> f64 {
        match self.suite {
            Suite::Ep => self.ep_episode_s,
            Suite::Step => self.step_episode_s,
            Suite::Hold => self.hold_episode_s,
            Suite::Cont => self.cont_episode_s,
        }
    }
}

impl Validate for TaskConfig {
    fn validate(&self, key: &str) -> Result<()> {
        for (axis, limit) in ["roll", "pitch", "yaw"].iter().zip(self.target_limit_rad_s) {
            check_non_negative(&format!("{}[{axis}]", join(key, "target_limit_rad_s")), limit)?;
        }
        check_positive(&join(key, "ep_episode_s"), self.ep_episode_s)?;
        check_positive(&join(key, "step_episode_s"), self.step_episode_s)?;
        check_change_times(&join(key, "step_change_times_s"), &self.step_change_times_s, self.step_episode_s)?;
        check_positive(&join(key, "hold_episode_s"), self.hold_episode_s)?;
        check_change_times(&join(key, "hold_change_times_s"), &self.hold_change_times_s, self.hold_episode_s)?;
        check_positive(&join(key, "cont_episode_s"), self.cont_episode_s)?;
        check_positive(&format!("{}[0]", join(key, "cont_hold_s")), self.cont_hold_s[0])?;
        check_positive(&format!("{}[1]", join(key, "cont_hold_s")), self.cont_hold_s[1])?;
        if self.cont_hold_s[1] < self.cont_hold_s[0] {
            return Err(Error::ConfigInvalid {
                key: join(key, "cont_hold_s"),
                reason: format!("[shortest, longest] must not decrease, got {:?}", self.cont_hold_s),
            });
        }
        check_range(&join(key, "cont_rest_probability"), self.cont_rest_probability, 0.0, 1.0)?;
        check_non_negative(&join(key, "cont_initial_rate_limit_rad_s"), self.cont_initial_rate_limit_rad_s)?;
        check_range(&join(key, "initial_rotor_speed_fraction"), self.initial_rotor_speed_fraction, 0.0, 1.0)?;
        if let Some(limit) = self.terminate_above_rate_rad_s {
            check_positive(&join(key, "terminate_above_rate_rad_s"), limit)?;
        }
        Ok(())
    }
}

/// Fails unless `times` increase and lie inside `(0, episode_s)`.
fn check_change_times(key: &str, times: &[f64], episode_s: f64) -> Result<()> {
    let mut last = 0.0;
    for (i, t) in times.iter().enumerate() {
        let k = format!("{key}[{i}]");
        check_positive(&k, *t)?;
        if *t <= last || *t >= episode_s {
            return Err(Error::ConfigInvalid {
                key: k,
                reason: format!("change times must increase and lie inside the episode (0, {episode_s}), got {t}"),
            });
        }
        last = *t;
    }
    Ok(())
}

/// The task reduced to step counts for a given physics step.
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    /// Steps per episode.
    pub episode_steps: u32,
    /// Steps at which a new target is drawn (empty for `ep` and `cont`).
    pub change_steps: Vec<u32>,
    /// `cont` only: shortest and longest hold of a target, in steps.
    pub random_hold_steps: Option<[u32; 2]>,
    /// Target bound per axis, rad/s.
    pub target_limit_rad_s: [f64; 3],
}

impl Schedule {
    /// Converts the task's times into step counts (rounded to the nearest
    /// step) for steps of `dt_s`.
    pub fn new(task: &TaskConfig, dt_s: f64) -> Schedule {
        let steps = |t: f64| (t / dt_s).round().max(1.0) as u32;
        let fixed = |episode_s: f64, changes: &[f64]| Schedule {
            episode_steps: steps(episode_s),
            change_steps: changes.iter().map(|t| steps(*t)).collect(),
            random_hold_steps: None,
            target_limit_rad_s: task.target_limit_rad_s,
        };
        match task.suite {
            Suite::Ep => fixed(task.ep_episode_s, &[]),
            Suite::Step => fixed(task.step_episode_s, &task.step_change_times_s),
            Suite::Hold => fixed(task.hold_episode_s, &task.hold_change_times_s),
            Suite::Cont => {
                Schedule { random_hold_steps: Some(task.cont_hold_s.map(steps)), ..fixed(task.cont_episode_s, &[]) }
            }
        }
    }

    /// Number of targets drawn at reset (a `cont` episode draws one, and
    /// each later one when the hold before it ends).
    pub fn segments(&self) -> usize {
        self.change_steps.len() + 1
    }

    /// `cont` only: draws the length of the next hold, in steps.
    pub fn draw_hold_steps(&self, rng: &mut Rng) -> Option<u32> {
        self.random_hold_steps.map(|[lo, hi]| rng.random_range(lo..=hi))
    }

    /// Draws one target: each axis uniform in `[−limit, limit]`.
    pub fn draw_target(&self, rng: &mut Rng) -> [f64; 3] {
        std::array::from_fn(|a| {
            let limit = self.target_limit_rad_s[a];
            if limit == 0.0 { 0.0 } else { rng.random_range(-limit..=limit) }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed;

    #[test]
    fn suite_names_round_trip() {
        for suite in Suite::ALL {
            assert_eq!(suite.name().parse::<Suite>(), Ok(suite));
        }
        assert!("loop".parse::<Suite>().is_err());
    }

    #[test]
    fn schedules_count_steps() {
        let task = TaskConfig { suite: Suite::Step, ..Default::default() };
        let s = Schedule::new(&task, 0.001);
        assert_eq!(s.episode_steps, 5000);
        assert_eq!(s.change_steps, vec![750, 3750]);
        assert_eq!(s.segments(), 3);
        let s = Schedule::new(&TaskConfig::default(), 0.001);
        assert_eq!((s.episode_steps, s.segments()), (1000, 1));
        // The length the schedule counts is the one `episode_s` reports.
        for suite in Suite::ALL {
            let task = TaskConfig { suite, ep_episode_s: 0.5, ..Default::default() };
            let steps = Schedule::new(&task, 0.001).episode_steps;
            assert!((f64::from(steps) * 0.001 - task.episode_s()).abs() < 1e-12, "{}", suite.name());
        }
    }

    #[test]
    fn targets_stay_in_range_and_cover_it() {
        let s = Schedule::new(&TaskConfig::default(), 0.001);
        let mut rng = seed::rng(5, &[]);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for _ in 0..10_000 {
            for v in s.draw_target(&mut rng) {
                assert!(v.abs() <= std::f64::consts::TAU);
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
        assert!(lo < -6.2 && hi > 6.2, "{lo} {hi}");
    }

    #[test]
    fn bad_change_times_are_named() {
        let task = TaskConfig { step_change_times_s: vec![3.0, 2.0], ..Default::default() };
        let err = task.validate("task").unwrap_err().to_string();
        assert!(err.contains("task.step_change_times_s[1]"), "{err}");
        let task = TaskConfig { step_change_times_s: vec![6.0], ..Default::default() };
        assert!(task.validate("task").is_err());
    }
}
