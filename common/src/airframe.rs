//! Airframes: the physical constants of a quadcopter, kept apart from state.
//!
//! An airframe is data. The shipped presets are TOML files under
//! `common/presets/airframes/` (each number with its source), embedded at
//! build time; a user adds an airframe by writing the same table into a
//! configuration file, no code needed.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::validate::{Preset, Validate, check_finite, check_non_negative, check_positive};

/// Spin direction of a rotor seen from above (looking down the body +z axis).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Spin {
    /// Counter-clockwise seen from above: the rotor's angular velocity points
    /// up (body −z), so its reaction torque on the body points down (+z,
    /// yaw right).
    Ccw,
    /// Clockwise seen from above: reaction torque about −z (yaw left).
    Cw,
}

impl Spin {
    /// Body-z component of the rotor's unit spin vector (FRD, z down).
    pub fn axis_z(self) -> f64 {
        match self {
            Spin::Ccw => -1.0,
            Spin::Cw => 1.0,
        }
    }
}

/// Physical constants of a quadcopter in the paper's motor numbering.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Airframe {
    /// Name shown in reports.
    pub name: String,
    /// Total mass, kg (free mode only).
    pub mass_kg: f64,
    /// Principal moments of inertia about body x, y, z, kg·m².
    pub inertia_kg_m2: [f64; 3],
    /// Rotor hub positions (x, y) in the FRD body frame, m, motors 1..4.
    pub rotor_positions_m: [[f64; 2]; 4],
    /// Spin direction of motors 1..4.
    pub rotor_spin: [Spin; 4],
    /// Thrust coefficient k_T: `T = k_T ω²`, N/(rad/s)².
    pub thrust_coefficient_n_s2_per_rad2: f64,
    /// Moment constant k_m: reaction torque `Q = k_m T`, m.
    pub moment_constant_m: f64,
    /// Largest rotor speed, reached at a PWM duty of 1, rad/s.
    pub max_rotor_speed_rad_s: f64,
    /// Motor time constant while speeding up, s.
    pub motor_time_constant_up_s: f64,
    /// Motor time constant while slowing down, s.
    pub motor_time_constant_down_s: f64,
    /// Propeller diameter, m.
    pub propeller_diameter_m: f64,
    /// Rotor drag coefficient (PX4 `rotorDragCoefficient`), N per (rad/s)
    /// of rotor speed per (m/s) of in-plane air speed. Free mode only.
    pub rotor_drag_coefficient: f64,
    /// Rotor inertia about its spin axis, kg·m², used only when
    /// `sim.rotor_inertia_reaction` is on.
    pub rotor_inertia_kg_m2: f64,
}

/// `(name, TOML text)` of every shipped airframe.
const PRESETS: &[(&str, &str)] = &[("iris", include_str!("../presets/airframes/iris.toml"))];

impl Airframe {
    /// The default airframe: PX4 SITL's 3DR Iris.
    pub fn iris() -> Airframe {
        Airframe::preset("iris").expect("the shipped iris preset parses and validates (tested)")
    }

    /// Roll, pitch and yaw torque per unit squared rotor speed of each motor,
    /// N·m/(rad/s)²: `torque = M · (ω₁², …, ω₄²)`.
    ///
    /// Thrust `T_i = k_T ω_i²` acts along −z at `r_i = (x_i, y_i, 0)`, so
    /// `r_i × (0, 0, −T_i) = (−y_i T_i, x_i T_i, 0)`; the reaction torque of a
    /// rotor is `k_m T_i` opposite to its spin vector.
    pub fn torque_matrix(&self) -> [[f64; 4]; 3] {
        let k_t = self.thrust_coefficient_n_s2_per_rad2;
        let mut m = [[0.0; 4]; 3];
        for i in 0..4 {
            let [x, y] = self.rotor_positions_m[i];
            m[0][i] = -y * k_t;
            m[1][i] = x * k_t;
            m[2][i] = -self.rotor_spin[i].axis_z() * self.moment_constant_m * k_t;
        }
        m
    }

    /// Largest angular acceleration about each body axis from rest, rad/s²:
    /// every motor that pushes the axis positive at full speed, the others
    /// stopped, divided by the moment of inertia.
    pub fn max_angular_acceleration_rad_s2(&self) -> [f64; 3] {
        let m = self.torque_matrix();
        let w2 = self.max_rotor_speed_rad_s.powi(2);
        std::array::from_fn(|axis| {
            let torque: f64 = m[axis].iter().filter(|c| **c > 0.0).map(|c| c * w2).sum();
            torque / self.inertia_kg_m2[axis]
        })
    }

    /// Rotor speed at which the four rotors together carry the weight, rad/s.
    pub fn hover_rotor_speed_rad_s(&self, gravity_m_s2: f64) -> f64 {
        (self.mass_kg * gravity_m_s2 / (4.0 * self.thrust_coefficient_n_s2_per_rad2)).sqrt()
    }
}

impl Preset for Airframe {
    const KIND: &'static str = "airframe";

    fn names() -> Vec<&'static str> {
        PRESETS.iter().map(|(name, _)| *name).collect()
    }

    fn preset(name: &str) -> Result<Self> {
        let (_, text) = PRESETS.iter().find(|(n, _)| *n == name).ok_or_else(|| Error::UnknownPreset {
            kind: Self::KIND,
            name: name.to_owned(),
            known: Self::names().join(", "),
        })?;
        let airframe: Airframe = toml::from_str(text).map_err(|e| Error::ConfigParse(e.to_string()))?;
        airframe.validate("airframe")?;
        Ok(airframe)
    }
}

impl Validate for Airframe {
    fn validate(&self, key: &str) -> Result<()> {
        check_positive(&format!("{key}.mass_kg"), self.mass_kg)?;
        for (axis, j) in ["x", "y", "z"].iter().zip(self.inertia_kg_m2) {
            check_positive(&format!("{key}.inertia_kg_m2[{axis}]"), j)?;
        }
        for (i, pos) in self.rotor_positions_m.iter().enumerate() {
            for c in pos {
                check_finite(&format!("{key}.rotor_positions_m[{i}]"), *c)?;
            }
        }
        check_positive(&format!("{key}.thrust_coefficient_n_s2_per_rad2"), self.thrust_coefficient_n_s2_per_rad2)?;
        check_finite(&format!("{key}.moment_constant_m"), self.moment_constant_m)?;
        if self.moment_constant_m < 0.0 {
            return Err(Error::ConfigInvalid {
                key: format!("{key}.moment_constant_m"),
                reason: format!("must be >= 0 (the spin sign comes from rotor_spin), got {}", self.moment_constant_m),
            });
        }
        check_positive(&format!("{key}.max_rotor_speed_rad_s"), self.max_rotor_speed_rad_s)?;
        check_positive(&format!("{key}.motor_time_constant_up_s"), self.motor_time_constant_up_s)?;
        check_positive(&format!("{key}.motor_time_constant_down_s"), self.motor_time_constant_down_s)?;
        check_positive(&format!("{key}.propeller_diameter_m"), self.propeller_diameter_m)?;
        check_non_negative(&format!("{key}.rotor_drag_coefficient"), self.rotor_drag_coefficient)?;
        check_non_negative(&format!("{key}.rotor_inertia_kg_m2"), self.rotor_inertia_kg_m2)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iris_preset_has_the_spec_values() {
        let a = Airframe::iris();
        assert_eq!(a.inertia_kg_m2, [0.029125, 0.029125, 0.055225]);
        assert_eq!(a.thrust_coefficient_n_s2_per_rad2, 5.84e-6);
        assert_eq!(a.moment_constant_m, 0.06);
        assert_eq!(a.max_rotor_speed_rad_s, 1100.0);
        assert_eq!(a.rotor_spin, [Spin::Ccw, Spin::Cw, Spin::Ccw, Spin::Cw]);
    }

    #[test]
    fn iris_derived_quantities_match_spec() {
        let a = Airframe::iris();
        // docs/reference/simulator.md §2: hover at 803 rad/s in free mode.
        let hover = a.hover_rotor_speed_rad_s(9.80665);
        assert!((hover - 803.0).abs() < 1.0, "hover {hover}");
        // docs/reference/simulator.md §2: "about 99 / 60 / 15 rad/s²" from the geometry; the
        // closed form from the table gives 101.9 / 63.1 / 15.4.
        let acc = a.max_angular_acceleration_rad_s2();
        let w2 = 1100.0f64.powi(2);
        let roll = (0.22 + 0.20) * 5.84e-6 * w2 / 0.029125;
        let pitch = 0.26 * 5.84e-6 * w2 / 0.029125;
        let yaw = 2.0 * 0.06 * 5.84e-6 * w2 / 0.055225;
        for (got, want) in acc.iter().zip([roll, pitch, yaw]) {
            assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
        }
        for (got, about) in acc.iter().zip([99.0, 60.0, 15.0]) {
            assert!((got / about - 1.0).abs() < 0.06, "{got} not about {about}");
        }
    }

    #[test]
    fn unknown_preset_names_the_known_ones() {
        let err = Airframe::preset("hexa").unwrap_err().to_string();
        assert!(err.contains("hexa") && err.contains("iris"), "{err}");
    }
}
