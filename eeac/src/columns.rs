//! The metric columns of the tables eeac writes — `results.csv` of a sweep,
//! `checkpoints.csv` of a report or a followed evaluation — each named once,
//! with how to read it off an evaluation [`Summary`] and how to write it
//! back, and the mean ± sample standard deviation with which the summaries
//! average a column over seed runs. A file's layout is a list of these
//! columns, and its header is built from the list.

use eeac_common::metrics::Summary;

/// One metric column.
#[derive(Clone, Copy)]
pub struct Column {
    /// Its name in a CSV header (and `eval/<name>` in TensorBoard).
    pub name: &'static str,
    /// Reads the metric off a summary.
    pub get: fn(&Summary) -> f64,
    /// Writes a value read from a file back into a summary.
    pub set: fn(&mut Summary, f64),
}

impl std::fmt::Debug for Column {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name)
    }
}

/// Defines each column from its name and the [`Summary`] field it holds.
macro_rules! columns {
    ($($(#[$doc:meta])* $id:ident = $name:literal, $field:ident $([$axis:literal])?;)*) => {
        $(
            $(#[$doc])*
            pub const $id: Column = Column {
                name: $name,
                get: |s| s.$field$([$axis])?,
                set: |s, v| s.$field$([$axis])? = v,
            };
        )*
        /// Every column, each once.
        #[cfg(test)]
        pub const ALL: &[Column] = &[$($id),*];
    };
}

columns! {
    /// Mean absolute rate error over time and axes, rad/s.
    MAE = "mae_rad_s", mae_rad_s;
    /// Roll MAE, rad/s.
    MAE_ROLL = "mae_roll_rad_s", mae_axis_rad_s[0];
    /// Pitch MAE, rad/s.
    MAE_PITCH = "mae_pitch_rad_s", mae_axis_rad_s[1];
    /// Yaw MAE, rad/s.
    MAE_YAW = "mae_yaw_rad_s", mae_axis_rad_s[2];
    /// Mean rotor speed, RPM.
    MOTOR = "mean_motor_rpm", mean_motor_rpm;
    /// Mean rotor speed change per step, RPM.
    MOTOR_DELTA = "mean_motor_delta_rpm", mean_motor_delta_rpm;
    /// Mean reward of the configured kind.
    REWARD = "mean_reward", mean_reward;
    /// Mean `eeac` reward.
    REWARD_EEAC = "mean_reward_eeac", mean_reward_eeac;
    /// Mean `gymfc` reward.
    REWARD_GYMFC = "mean_reward_gymfc", mean_reward_gymfc;
    /// Paper eq. (10) energy per episode, J.
    ENERGY_PAPER = "energy_paper_j", energy_paper_j;
    /// Paper eq. (10) summed over steps, W·steps.
    ENERGY_PAPER_SUM = "energy_paper_sum", energy_paper_sum;
    /// Shaft energy per episode, J.
    ENERGY_MECH = "energy_mech_j", energy_mech_j;
    /// Mean shaft power, W.
    MECH_POWER = "mean_mech_power_w", mean_mech_power_w;
}

/// The names of `columns`, comma-separated (a header's metric part).
pub fn header(columns: &[Column]) -> String {
    columns.iter().map(|c| c.name).collect::<Vec<_>>().join(",")
}

/// Mean and sample standard deviation (the `n - 1` denominator) of
/// `values`. The deviation is `None` below two values, where it is not
/// defined; the mean of no values is NaN, so that an empty cell of a
/// summary shows as NaN, a ratio with it is NaN, and a ranking puts it
/// last, rather than passing for a measured 0.
pub fn mean_std(values: &[f64]) -> (f64, Option<f64>) {
    let n = values.len();
    if n == 0 {
        return (f64::NAN, None);
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, None);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, Some(var.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_is_the_sample_standard_deviation_and_nan_when_empty() {
        let (m, s) = mean_std(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!((s.expect("four values") - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(mean_std(&[2.0]), (2.0, None));
        let (m, s) = mean_std(&[]);
        assert!(m.is_nan() && s.is_none(), "{m} {s:?}");
    }

    #[test]
    fn every_column_writes_back_what_it_reads_and_names_are_unique() {
        let mut s = Summary::default();
        for (i, c) in ALL.iter().enumerate() {
            (c.set)(&mut s, i as f64 + 0.5);
        }
        for (i, c) in ALL.iter().enumerate() {
            assert_eq!((c.get)(&s), i as f64 + 0.5, "{} reads another field than it writes", c.name);
        }
        let mut names: Vec<&str> = ALL.iter().map(|c| c.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), ALL.len());
        assert_eq!(header(&[MAE, MAE_ROLL]), "mae_rad_s,mae_roll_rad_s");
    }
}
