//! Unit tests of the report: its CSV rows, smoothing, ranks and ranking
//! table, and the PNG header reader.

use super::*;

#[test]
fn a_checkpoint_row_reads_back_to_the_same_bits() {
    let s = Summary {
        mae_rad_s: 0.1 + 0.2,
        mae_axis_rad_s: [1.0 / 3.0, f64::MIN_POSITIVE, -2.5e-300],
        mean_motor_rpm: 12_345.678_901_234_5,
        mean_motor_delta_rpm: 7.0,
        mean_reward_eeac: -0.987_654_321,
        mean_reward_gymfc: f64::EPSILON,
        energy_paper_j: 1e300,
        energy_paper_sum: 3.0e-7,
        energy_mech_j: 42.0,
        mean_mech_power_w: std::f64::consts::PI,
        ..Summary::default()
    };
    let row = checkpoint_row("run-a", 200_000, &s);
    assert_eq!(
        checkpoints_header(),
        "run,step,mae_rad_s,mae_roll_rad_s,mae_pitch_rad_s,mae_yaw_rad_s,mean_motor_rpm,mean_motor_delta_rpm,\
         mean_reward_eeac,mean_reward_gymfc,energy_paper_j,energy_paper_sum,energy_mech_j,mean_mech_power_w",
        "the header of existing files"
    );
    let (run, step, back) = parse_checkpoint_row(&row).expect("parses");
    for c in CHECKPOINT_COLUMNS {
        assert_eq!((c.get)(&back).to_bits(), (c.get)(&s).to_bits(), "{} read back into another field", c.name);
    }
    assert_eq!((run.as_str(), step), ("run-a", 200_000));
    assert_eq!(checkpoint_row(&run, step, &back), row);
    assert_eq!(back.mae_rad_s.to_bits(), s.mae_rad_s.to_bits());
    assert_eq!(back.mae_axis_rad_s.map(f64::to_bits), s.mae_axis_rad_s.map(f64::to_bits));
    assert!(parse_checkpoint_row("run-a,1,2").is_err());
    assert!(parse_checkpoint_row(&row.replace("run-a,200000", "run-a,x")).is_err());
}

#[test]
fn trailing_mean_matches_hand_computation() {
    let p: Vec<(f64, f64)> = [1.0, 2.0, 3.0, 10.0].iter().enumerate().map(|(i, y)| (i as f64, *y)).collect();
    let s: Vec<f64> = smooth(&p, 2).into_iter().map(|(_, y)| y).collect();
    assert_eq!(s, [1.0, 1.5, 2.5, 6.5]);
}

#[test]
fn ranks_are_competition_ranks_in_the_metric_s_direction() {
    assert_eq!(ranks(&[0.3, 0.1, 0.3, 0.2], false), [3, 1, 3, 2]);
    assert_eq!(ranks(&[-0.3, -0.1, -0.2], true), [3, 1, 2]);
    assert_eq!(ranks(&[f64::NAN, 1.0, 2.0], false), [3, 1, 2]);
}

#[test]
fn the_ranking_orders_rows_by_mae_and_ranks_each_column() {
    let row = |name: &str, mae: f64, reward: f64, seeds: usize| Ranked {
        name: name.into(),
        seeds,
        values: (0..RANKED.len())
            .map(|m| match m {
                0 => (mae, (seeds > 1).then_some(0.01)),
                5 => (reward, None),
                _ => (1.0, None),
            })
            .collect(),
    };
    let md = ranking_markdown(&[row("PID", 0.4, -0.2, 0), row("a", 0.5, -0.1, 1), row("sw/0-x", 0.3, -0.3, 3)]);
    let lines: Vec<&str> = md.lines().filter(|l| l.starts_with("| ") && !l.starts_with("| controller")).collect();
    assert!(lines[0].starts_with("| sw/0-x | 3 | 0.300 ± 0.010 (1) |"), "{md}");
    assert!(lines[1].starts_with("| PID | – | 0.400 (2) |"), "{md}");
    assert!(lines[2].starts_with("| a | 1 | 0.500 (3) |"), "{md}");
    // The eeac reward ranks the other way, and ties share rank 1.
    assert!(lines[2].contains("| -0.100 (1) |") && lines[0].contains("| -0.300 (3) |"), "{md}");
    assert!(lines[1].contains("| 1.000 (1) |"), "{md}");
}

#[test]
fn png_size_reads_the_header() {
    let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec();
    png.extend(1200u32.to_be_bytes());
    png.extend(560u32.to_be_bytes());
    assert_eq!(png_size(&png), Some((1200, 560)));
    assert_eq!(png_size(b"GIF89a"), None);
}
