//! `eeac sweep` from the outside: a tiny grid trained, evaluated and
//! summarised, then resumed without retraining or re-evaluating anything;
//! and a bad grid key refused before anything runs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use eeac_common::task::Suite;

use crate::{run, scratch, stderr};

/// Two points (one named, one from an axis) of a few thousand steps: 2
/// actors × 2 envs × 500 steps = 2000 steps per update, a checkpoint at each.
/// The named point also trains on 0.5 s `ep` episodes, which must not change
/// the episodes it is evaluated on.
const TINY_GRID: &str = r#"
base = "eeac"
steps = 4000
[set]
"run.envs_per_actor" = 2
"run.actors" = 2
"ppo.num_steps" = 500
"run.checkpoint_every_steps" = 2000
[axes]
"reward.alpha" = [5.0]
[[point]]
name = "no-ou"
set = { "actuator_noise.enabled" = false, "task.ep_episode_s" = 0.5 }
"#;

fn sweep(dir: &Path, grid: &str, extra: &[&str]) -> std::process::Output {
    let grid_path = dir.join("grid.toml");
    std::fs::write(&grid_path, grid).expect("write grid");
    let out = dir.join("out");
    let mut args = vec!["sweep", "--grid", grid_path.to_str().expect("utf-8"), "--out", out.to_str().expect("utf-8")];
    args.extend_from_slice(extra);
    run(&args)
}

/// `results.csv` as maps from column name to value (no field of this grid
/// needs CSV quoting).
fn results(out: &Path) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(out.join("results.csv")).expect("results.csv written");
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().expect("header").split(',').map(str::to_owned).collect();
    lines.map(|l| header.iter().cloned().zip(l.split(',').map(str::to_owned)).collect()).collect()
}

/// Every file under the run directories with its modification time.
fn run_files(out: &Path) -> BTreeMap<PathBuf, SystemTime> {
    let mut files = BTreeMap::new();
    let mut stack = vec![out.join("runs")];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("readable") {
            let entry = entry.expect("entry");
            let meta = entry.metadata().expect("metadata");
            if meta.is_dir() {
                stack.push(entry.path());
            } else {
                files.insert(entry.path(), meta.modified().expect("mtime"));
            }
        }
    }
    files
}

const METRICS: [&str; 11] = [
    "mae_rad_s",
    "mae_roll_rad_s",
    "mae_pitch_rad_s",
    "mae_yaw_rad_s",
    "mean_motor_rpm",
    "mean_motor_delta_rpm",
    "energy_mech_j",
    "energy_paper_j",
    "energy_paper_sum",
    "mean_reward",
    "mean_mech_power_w",
];

#[test]
fn tiny_sweep_trains_evaluates_summarises_and_resumes_without_redoing_anything() {
    let dir = scratch("sweep-tiny");
    let args = ["--seeds", "2", "--jobs", "2", "--episodes", "2", "--select", "best"];
    let first = sweep(&dir, TINY_GRID, &args);
    let log = stderr(&first);
    assert!(first.status.success(), "{log}");
    let out = dir.join("out");

    let rows = results(&out);
    assert_eq!(rows.len(), 2 * 2 * Suite::ALL.len() * 2 * 2, "points × seeds × suites × noise × controllers");
    for r in &rows {
        for m in METRICS {
            let v: f64 = r[m].parse().expect("a number");
            assert!(v.is_finite(), "{m} = {v} in {r:?}");
        }
        assert!(["2000", "4000"].contains(&r["step"].as_str()), "{r:?}");
        assert_eq!(r["episodes"], "2");
    }
    // Named point first, then the axis point.
    let names: BTreeMap<&str, &str> = rows.iter().map(|r| (r["point"].as_str(), r["name"].as_str())).collect();
    assert_eq!(names, BTreeMap::from([("0", "no-ou"), ("1", "reward.alpha=5")]));
    // Every (point, seed, suite, noise, controller) exactly once.
    let mut cells = BTreeMap::new();
    for r in &rows {
        let key = (&r["point"], &r["seed"], &r["suite"], &r["actuator_noise"], &r["controller"]);
        assert!(cells.insert(key, r).is_none(), "duplicate row {key:?}");
    }
    for suite in Suite::ALL.iter() {
        for point in ["0", "1"] {
            for noise in ["off", "on"] {
                let pid = |seed: &str| {
                    let key = (
                        &point.to_owned(),
                        &seed.to_owned(),
                        &suite.name().to_owned(),
                        &noise.to_owned(),
                        &"pid".to_owned(),
                    );
                    let r = cells.get(&key).unwrap_or_else(|| panic!("no row {key:?}"));
                    METRICS.map(|m| r[m].clone())
                };
                assert_eq!(pid("1"), pid("2"), "the PID does not depend on the seed ({point}, {suite:?}, {noise})");
            }
        }
    }
    // Every point is evaluated on the base's episodes: the PID flies the same
    // way for the point trained on 0.5 s `ep` episodes and for the other (only
    // the reward, whose alpha is the point's own, differs).
    let flown: Vec<&str> = METRICS.into_iter().filter(|m| *m != "mean_reward").collect();
    for r in rows.iter().filter(|r| r["point"] == "0" && r["controller"] == "pid") {
        let key = (&"1".to_owned(), &r["seed"], &r["suite"], &r["actuator_noise"], &r["controller"]);
        let other = cells[&key];
        for m in &flown {
            assert_eq!(r[*m], other[*m], "{m}: {r:?} against {other:?}");
        }
    }
    for file in ["sweep.toml", "points.csv", "summary.md", "mae-energy.png", "mae-energy.svg"] {
        assert!(out.join(file).is_file(), "{file} missing; log:\n{log}");
    }
    let summary = std::fs::read_to_string(out.join("summary.md")).expect("summary");
    assert!(summary.contains("## Ranking") && summary.contains("no-ou"), "{summary}");
    assert!(out.join("runs/0-no-ou/config.toml").is_file());
    assert!(out.join("runs/1-reward.alpha_5/s2/train.log").is_file());
    assert!(log.contains("[sweep 4/4]") && log.contains("trained 4000 steps"), "{log}");

    // `eeac report` takes the sweep: each point is one entry of the ranking,
    // averaged over its two seeds, beside the PID.
    let report = dir.join("report");
    let result = run(&[
        "report",
        "--run",
        out.to_str().expect("utf-8"),
        "--out",
        report.to_str().expect("utf-8"),
        "--episodes",
        "2",
    ]);
    assert!(result.status.success(), "{}", stderr(&result));
    let md = std::fs::read_to_string(report.join("summary.md")).expect("summary");
    let ranking = md.split("## Ranking").nth(1).expect("a ranking section");
    for name in ["| PID | – |", "| out/0-no-ou | 2 |", "| out/1-reward.alpha_5 | 2 |"] {
        assert!(ranking.contains(name), "{name} missing: {ranking}");
    }
    assert!(ranking.contains(" ± "), "mean ± std over seeds: {ranking}");
    // Only the newest checkpoint of each seed run is evaluated.
    let csv = std::fs::read_to_string(report.join("checkpoints.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 1 + 4, "{csv}");
    assert!(csv.contains("out/0-no-ou/s2,4000,"), "{csv}");

    // Again: nothing is trained or evaluated.
    let before = run_files(&out);
    let again = sweep(&dir, TINY_GRID, &args);
    let log = stderr(&again);
    assert!(again.status.success(), "{log}");
    assert_eq!(log.matches("already in results.csv, skipped").count(), 4, "{log}");
    assert!(!log.contains("trained") && !log.contains("evaluated"), "{log}");
    assert_eq!(results(&out).len(), rows.len());
    assert_eq!(run_files(&out), before, "no run file was written again");

    // Another grid in the same directory is refused.
    let other = sweep(&dir, &TINY_GRID.replace("[5.0]", "[6.0]"), &args);
    assert!(!other.status.success());
    assert!(stderr(&other).contains("different grid"), "{}", stderr(&other));
}

#[test]
fn a_misspelt_grid_key_is_refused_by_name_before_anything_runs() {
    let dir = scratch("sweep-bad-key");
    let grid = "base = \"eeac\"\nsteps = 4000\n[axes]\n\"ppo.learnin_rate\" = [1e-4, 3e-4]\n";
    let out = sweep(&dir, grid, &["--seeds", "1"]);
    assert!(!out.status.success());
    let log = stderr(&out);
    assert!(log.contains("ppo.learnin_rate") && log.contains("unknown field"), "{log}");
    assert!(!dir.join("out").exists(), "nothing may be written for a bad grid");
}
