//! `eeac eval` and `eeac tune-pid` from the outside.

use crate::{run, scratch, stderr, stdout};

fn json(args: &[&str]) -> serde_json::Value {
    let out = run(args);
    assert!(out.status.success(), "{}", stderr(&out));
    serde_json::from_str(&stdout(&out)).expect("--json prints one JSON document")
}

#[test]
fn eval_pid_json_reports_every_metric() {
    let v = json(&["eval", "--controller", "pid", "--suite", "ep", "--episodes", "4", "--seed", "3", "--json"]);
    assert_eq!(v["controller"], "pid:iris");
    assert_eq!(v["suite"], "ep");
    let s = &v["summary"];
    assert_eq!(s["episodes"], 4);
    for key in [
        "mae_rad_s",
        "mean_motor_rpm",
        "mean_motor_delta_rpm",
        "mean_reward",
        "mean_reward_eeac",
        "mean_reward_gymfc",
        "energy_paper_j",
        "energy_paper_sum",
        "energy_mech_j",
        "mean_mech_power_w",
    ] {
        assert!(s[key].as_f64().is_some_and(f64::is_finite), "{key}: {}", s[key]);
    }
    let mae = s["mae_rad_s"].as_f64().expect("number");
    // Tracking from rest: well below doing nothing (π rad/s), above zero.
    assert!(mae > 0.1 && mae < 2.0, "{mae}");
    assert_eq!(s["mae_axis_rad_s"].as_array().map(Vec::len), Some(3));
}

#[test]
fn same_seed_gives_the_same_report_and_another_seed_does_not() {
    let args = ["eval", "--episodes", "3", "--seed", "9", "--json"];
    assert_eq!(json(&args), json(&args));
    assert_ne!(json(&args)["summary"], json(&["eval", "--episodes", "3", "--seed", "10", "--json"])["summary"]);
}

#[test]
fn eval_step_writes_trace_csv_and_plots() {
    let dir = scratch("trace");
    let csv = dir.join("step.csv");
    let png = dir.join("step.png");
    let out = run(&[
        "eval",
        "--controller",
        "pid",
        "--suite",
        "step",
        "--episodes",
        "1",
        "--trace",
        csv.to_str().expect("utf-8 path"),
        "--plot",
        png.to_str().expect("utf-8 path"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("step response"), "{}", stdout(&out));
    let text = std::fs::read_to_string(&csv).expect("trace written");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    assert_eq!(header[0], "t_s");
    assert!(header.contains(&"target_roll_rad_s") && header.contains(&"rotor4_rad_s") && header.contains(&"action1"));
    let rows: Vec<Vec<f64>> =
        lines.map(|l| l.split(',').map(|f| f.parse().expect("numeric field")).collect()).collect();
    assert_eq!(rows.len(), 5000, "5 s at 1 ms");
    assert!(rows.iter().all(|r| r.len() == header.len()));
    assert!((rows[4999][0] - 5.0).abs() < 1e-9);
    // The targets change at 0.75 s and 3.75 s.
    let roll_target = |k: usize| rows[k][1];
    assert_ne!(roll_target(749), roll_target(750));
    assert_ne!(roll_target(3749), roll_target(3750));
    assert_eq!(roll_target(751), roll_target(3749));
    // The observation the PID acted on follows: 7 values, the rate error
    // against the previous step's true rates (no gyro noise by default).
    let obs0 = header.iter().position(|h| *h == "obs0").expect("observation columns");
    assert_eq!(&header[obs0..], ["obs0", "obs1", "obs2", "obs3", "obs4", "obs5", "obs6"]);
    let omega_roll = header.iter().position(|h| *h == "omega_roll_rad_s").expect("column");
    for k in [1, 750, 4000] {
        let want = (rows[k][1] - rows[k - 1][omega_roll]) as f32;
        assert_eq!(rows[k][obs0] as f32, want, "rate error seen at step {k}");
    }
    let png_bytes = std::fs::read(&png).expect("png written");
    assert_eq!(&png_bytes[..8], b"\x89PNG\r\n\x1a\n");
    let svg = std::fs::read_to_string(dir.join("step.svg")).expect("svg written");
    assert!(svg.contains("<svg") && svg.contains("roll rate"));
}

#[test]
fn default_task_flies_the_benchmark_episodes_whatever_the_configuration_says() {
    let dir = scratch("default-task");
    let config = dir.join("short.toml");
    std::fs::write(&config, "[task]\nep_episode_s = 0.5\n").expect("write config");
    let trace_rows = |extra: &[&str]| {
        let csv = dir.join("ep.csv");
        let mut args = vec!["eval", "--config", config.to_str().expect("utf-8"), "--suite", "ep", "--episodes", "1"];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--trace", csv.to_str().expect("utf-8")]);
        let out = run(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        std::fs::read_to_string(&csv).expect("trace written").lines().count() - 1
    };
    assert_eq!(trace_rows(&[]), 500, "the configuration's 0.5 s episodes");
    assert_eq!(trace_rows(&["--default-task"]), 1000, "the default 1 s episodes");
}

#[test]
fn bad_configuration_fails_naming_the_key() {
    let dir = scratch("badconfig");
    for (text, needle) in [
        ("[sim]\ndt = 0.001\n", "unknown field `dt`"),
        ("[sim]\ndt_s = nan\n", "sim.dt_s"),
        ("[reward]\nalpha = -1.0\n", "reward.alpha"),
        ("[reward]\npower_weight = nan\n", "reward.power_weight"),
        ("[ppo]\ncaps_temporal_weight = -0.1\n", "ppo.caps_temporal_weight"),
        ("[ppo]\ncaps_spatial_weight = nan\n", "ppo.caps_spatial_weight"),
        ("[ppo]\ncaps_spatial_std = 0.0\n", "ppo.caps_spatial_std"),
        ("[ppo]\nexploration_correlation = 1.0\n", "ppo.exploration_correlation"),
        ("[ppo]\nexploration_correlation = -0.5\n", "ppo.exploration_correlation"),
        ("[ppo]\nlog_std_final = nan\n", "ppo.log_std_final"),
        ("[ppo]\nlog_std_final = -3.0\nlog_std_min = -4.0\n", "ppo.log_std_min"),
        ("[reward]\nrotor_change_weight = -1.0\n", "reward.rotor_change_weight"),
        ("[reward]\nspin_down_weight = nan\n", "reward.spin_down_weight"),
        ("[reward]\nchange_charges_from_step = -1\n", "change_charges_from_step"),
        ("[reward]\ncommand_change_weight = -0.5\n", "reward.command_change_weight"),
        ("[obs]\nduty_residual = 1\n", "duty_residual"),
        ("[actuator_noise]\nsigma = inf\n", "actuator_noise.sigma"),
        ("pid = \"fast\"\n", "fast"),
        ("[residual]\nthrottle = 1.5\n", "residual.throttle"),
        ("[residual]\ngains = \"fast\"\n", "fast"),
        ("[residual]\nenabled = 1\n", "enabled"),
    ] {
        let path = dir.join("bad.toml");
        std::fs::write(&path, text).expect("write config");
        let out = run(&["eval", "--episodes", "1", "--config", path.to_str().expect("utf-8 path")]);
        assert!(!out.status.success(), "{text} was accepted");
        let err = stderr(&out);
        assert!(err.contains(needle), "{text}: {err}");
        assert!(stdout(&out).is_empty(), "no report on error");
    }
    let out = run(&["eval", "--config", "/nonexistent/eeac.toml"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("/nonexistent/eeac.toml"));
}

#[test]
fn wrong_flags_are_refused_with_usage() {
    for args in [
        &["eval", "--episodes", "0"][..],
        &["eval", "--suite", "loop"],
        &["eval", "--controller", "magic"],
        &["eval", "--frobnicate"],
        &["eval", "--controller", "constant", "--duty", "1.5"],
    ] {
        let out = run(args);
        assert!(!out.status.success(), "{args:?} was accepted");
        assert!(!stderr(&out).is_empty());
    }
}

#[test]
fn tune_pid_prints_a_loadable_gain_table() {
    let out = run(&["tune-pid", "--episodes", "1", "--rounds", "1", "--seed", "4"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let dir = scratch("tune");
    let path = dir.join("tuned.toml");
    std::fs::write(&path, stdout(&out)).expect("write gains");
    let v = json(&["eval", "--episodes", "1", "--json", "--config", path.to_str().expect("utf-8 path")]);
    assert_eq!(v["controller"], "pid:tuned");
}
