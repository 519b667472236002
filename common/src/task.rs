//! The attitude-rate task: episodes, target suites and termination.
//!
//! * `ep` (GymFC's `_Ep` environments): one target per axis drawn from
//!   `U(−limit, limit)` at reset and held for the whole episode (1 s).
//! * `step` (the paper's Fig. 9): a 5 s episode whose targets are redrawn at
//!   t = 0.75 s and t = 3.75 s, so a controller's step responses can be read.
//!   The first target is drawn at reset like the others.
//!
//! Every episode starts from rest: body rates zero and the rotors stopped (as
//! GymFC's reset does), or at `initial_rotor_speed_fraction · ω_max`.
//! Episodes end by truncation at their length. Termination is available
//! (`terminate_above_rate_rad_s`) but off by default: every reward here is a
//! penalty, so an early end would be a reward, and a policy could learn to
//! spin up on purpose.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::config::{Validate, check_non_negative, check_positive, check_range, join};
use crate::error::{Error, Result};
use crate::seed::Rng;

/// Target suites.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Suite {
    /// One random target per episode (training and the paper's metrics).
    #[default]
    Ep,
    /// Targets that change at set times (step responses, Fig. 9).
    Step,
}

impl Suite {
    /// Every suite.
    pub const ALL: [Suite; 2] = [Suite::Ep, Suite::Step];

    /// The suite's name in configuration files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Suite::Ep => "ep",
            Suite::Step => "step",
        }
    }
}

impl std::str::FromStr for Suite {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Suite::ALL
            .into_iter()
            .find(|suite| suite.name() == s)
            .ok_or_else(|| format!("unknown suite `{s}` (known: ep, step)"))
    }
}

/// The `[task]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    /// Which suite the environment draws targets from.
    pub suite: Suite,
    /// Targets are drawn from `U(−limit, limit)` per axis (roll, pitch, yaw),
    /// rad/s (spec/SIM.md §3: 2π rad/s on every axis).
    pub target_limit_rad_s: [f64; 3],
    /// Length of an `ep` episode, s.
    pub ep_episode_s: f64,
    /// Length of a `step` episode, s.
    pub step_episode_s: f64,
    /// Times at which the `step` suite draws new targets, s, increasing.
    pub step_change_times_s: Vec<f64>,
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
            initial_rotor_speed_fraction: 0.0,
            terminate_above_rate_rad_s: None,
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
        let mut last = 0.0;
        for (i, t) in self.step_change_times_s.iter().enumerate() {
            let k = format!("{}[{i}]", join(key, "step_change_times_s"));
            check_positive(&k, *t)?;
            if *t <= last || *t >= self.step_episode_s {
                return Err(Error::ConfigInvalid {
                    key: k,
                    reason: format!(
                        "change times must increase and lie inside the episode (0, {}), got {t}",
                        self.step_episode_s
                    ),
                });
            }
            last = *t;
        }
        check_range(&join(key, "initial_rotor_speed_fraction"), self.initial_rotor_speed_fraction, 0.0, 1.0)?;
        if let Some(limit) = self.terminate_above_rate_rad_s {
            check_positive(&join(key, "terminate_above_rate_rad_s"), limit)?;
        }
        Ok(())
    }
}

/// The task reduced to step counts for a given physics step.
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    /// Steps per episode.
    pub episode_steps: u32,
    /// Steps at which a new target is drawn (empty for `ep`).
    pub change_steps: Vec<u32>,
    /// Target bound per axis, rad/s.
    pub target_limit_rad_s: [f64; 3],
}

impl Schedule {
    /// Converts the task's times into step counts (rounded to the nearest
    /// step) for steps of `dt_s`.
    pub fn new(task: &TaskConfig, dt_s: f64) -> Schedule {
        let steps = |t: f64| (t / dt_s).round().max(1.0) as u32;
        match task.suite {
            Suite::Ep => Schedule {
                episode_steps: steps(task.ep_episode_s),
                change_steps: Vec::new(),
                target_limit_rad_s: task.target_limit_rad_s,
            },
            Suite::Step => Schedule {
                episode_steps: steps(task.step_episode_s),
                change_steps: task.step_change_times_s.iter().map(|t| steps(*t)).collect(),
                target_limit_rad_s: task.target_limit_rad_s,
            },
        }
    }

    /// Number of targets an episode uses.
    pub fn segments(&self) -> usize {
        self.change_steps.len() + 1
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
