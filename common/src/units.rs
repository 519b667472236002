//! Unit conversions. SI is used everywhere inside; RPM appears only in
//! reports because the paper reports RPM.

/// Converts an angular speed from rad/s to revolutions per minute.
#[inline]
pub fn rad_s_to_rpm(omega_rad_s: f64) -> f64 {
    omega_rad_s * 60.0 / std::f64::consts::TAU
}

/// Converts an angular speed from rad/s to revolutions per second.
#[inline]
pub fn rad_s_to_rev_s(omega_rad_s: f64) -> f64 {
    omega_rad_s / std::f64::consts::TAU
}

/// Converts rad/s to deg/s (the PID gains are defined on errors in deg/s).
#[inline]
pub fn rad_s_to_deg_s(omega_rad_s: f64) -> f64 {
    omega_rad_s.to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_match_closed_forms() {
        assert!((rad_s_to_rpm(std::f64::consts::TAU) - 60.0).abs() < 1e-12);
        assert!((rad_s_to_rev_s(std::f64::consts::PI) - 0.5).abs() < 1e-15);
        assert!((rad_s_to_deg_s(std::f64::consts::PI) - 180.0).abs() < 1e-12);
    }
}
