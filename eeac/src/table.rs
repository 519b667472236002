//! Plain-text tables for people.

use eeac_common::metrics::Summary;

/// The metrics of a summary as an aligned two-column table (plus a step
/// response block when there is one).
pub fn summary(s: &Summary) -> String {
    let a = s.mae_axis_rad_s;
    let rows = [
        ("MAE", format!("{:.4} rad/s", s.mae_rad_s)),
        ("MAE roll / pitch / yaw", format!("{:.4} / {:.4} / {:.4} rad/s", a[0], a[1], a[2])),
        ("mean motor speed", format!("{:.1} RPM", s.mean_motor_rpm)),
        ("mean motor speed change", format!("{:.3} RPM/step", s.mean_motor_delta_rpm)),
        ("mean reward", format!("{:.5}", s.mean_reward)),
        ("mean reward eeac / gymfc", format!("{:.5} / {:.5}", s.mean_reward_eeac, s.mean_reward_gymfc)),
        ("energy, paper eq. 10", format!("{:.4} J ({:.1} summed over steps)", s.energy_paper_j, s.energy_paper_sum)),
        ("energy, shaft", format!("{:.2} J (mean {:.1} W)", s.energy_mech_j, s.mean_mech_power_w)),
    ];
    let width = rows.iter().map(|(k, _)| k.len()).max().unwrap_or(0);
    let mut out = String::new();
    for (k, v) in rows {
        out += &format!("  {k:<width$}  {v}\n");
    }
    if s.step_response.iter().any(|r| r.count > 0) {
        out += "  step response      rise 10-90%   overshoot   settling (10%)   changes\n";
        for (name, r) in ["roll", "pitch", "yaw"].iter().zip(s.step_response) {
            out += &format!(
                "    {name:<16} {:>8.1} ms  {:>8.1} %  {:>11.1} ms  {:>8} ({:.0}% rose, {:.0}% settled)\n",
                r.mean_rise_time_s * 1e3,
                r.mean_overshoot_pct,
                r.mean_settling_time_s * 1e3,
                r.count,
                r.rose_fraction * 100.0,
                r.settled_fraction * 100.0
            );
        }
    }
    out
}
